//! Errors of an evaluation run, and when rerunning with `--resume` helps.

use std::path::{Path, PathBuf};

/// Errors of an evaluation run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvalRunError {
    /// The agent loop, an env or the model failed.
    #[error(transparent)]
    Core(#[from] adanav::CoreError),
    /// Scoring failed.
    #[error("scoring: {0}")]
    Score(#[from] adanav_eval::EvalError),
    /// A file could not be read or written.
    #[error("{path}: {problem}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong and what to do.
        problem: String,
    },
    /// Appending a finished episode's record failed mid-run (a full disk, a quota): the
    /// records before it are intact and nothing of this one was kept.
    #[error("{path}: writing a record failed: {source} (the records before it are kept)")]
    Write {
        /// The records file.
        path: PathBuf,
        /// The failed write.
        #[source]
        source: std::io::Error,
    },
}

/// What a front end appends to a failure that rerunning with `--resume` continues.
pub const RESUME_HINT: &str = " (rerun with --resume to continue)";

impl EvalRunError {
    /// Whether rerunning with `--resume` can continue where this failure stopped: a failed
    /// model call (a server down, a timeout) or record write (a full disk) mid-run. Not a
    /// refused input or resume, nor an episode the env refuses (rerunning meets it again).
    pub fn resumable(&self) -> bool {
        match self {
            EvalRunError::Write { .. } => true,
            EvalRunError::Core(e) => matches!(e, adanav::CoreError::Model { .. }),
            _ => false,
        }
    }

    /// The hint a front end appends to this failure: [`RESUME_HINT`] where resuming helps.
    pub fn resume_hint(&self) -> &'static str {
        if self.resumable() {
            RESUME_HINT
        } else {
            ""
        }
    }
}

pub(crate) fn file_err(path: &Path, problem: impl std::fmt::Display) -> EvalRunError {
    EvalRunError::File {
        path: path.to_path_buf(),
        problem: problem.to_string(),
    }
}
