//! The core crate's error type: every variant names the file, field or call at fault and,
//! where it helps, what to do about it.

use std::path::PathBuf;

/// Errors from the AdaNav core (entropy, UAR block, calibration, agent loop, training).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CoreError {
    /// A tensor operation failed (shape mismatch inside candle, bad dtype, ...).
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file does not parse as the expected type.
    #[error(
        "{path}: not a valid {what} file: {source} (is it truncated or from another version?)"
    )]
    Json {
        /// The file.
        path: PathBuf,
        /// What the file should hold, e.g. "calibration".
        what: &'static str,
        /// The parser's message.
        #[source]
        source: serde_json::Error,
    },
    /// A configuration value cannot be used.
    #[error("config field `{field}`: {problem}")]
    Config {
        /// The field, e.g. `train.group_size`.
        field: &'static str,
        /// What is wrong and what to do.
        problem: String,
    },
    /// A weights, optimizer or checkpoint file does not match what the run expects.
    #[error("{path}: {problem}")]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong (missing tensor, wrong shape, other mode set, ...).
        problem: String,
    },
    /// The base model failed or returned something the agent loop cannot use.
    #[error("model call `{call}` failed for episode {episode_id}: {problem}")]
    Model {
        /// Which call: `begin`, `act`, `reason` or `end`.
        call: &'static str,
        /// The episode concerned (empty when the whole batch failed).
        episode_id: String,
        /// What went wrong.
        problem: String,
        /// The backend's own error, when it has one (e.g. `adanav_model::ModelError`:
        /// downcast it to tell a refused request from a server that is down).
        #[source]
        source: Option<Box<dyn std::error::Error + Send + Sync>>,
    },
    /// A call to the model broke the `NavModel` contract (a slot out of range or named
    /// twice in one call, an episode begun out of slot order): a fault of the calling loop,
    /// not of the model or of a setting.
    #[error("model call `{call}` is malformed: {problem}")]
    Request {
        /// Which call: `begin`, `act`, `reason` or `end`.
        call: &'static str,
        /// What the request got wrong.
        problem: String,
    },
    /// The environment failed.
    #[error("environment failed for episode {episode_id}: {problem}")]
    Env {
        /// The episode concerned.
        episode_id: String,
        /// What went wrong.
        problem: String,
    },
    /// Calibration got no usable entropies.
    #[error("calibration: {problem}")]
    Calibration {
        /// What is missing and what to do.
        problem: String,
    },
    /// Something the code guarantees did not hold: a bug, not a bad input or setting.
    #[error(
        "internal error: {what} (a bug in adanav: please report it with the command that gave it)"
    )]
    Invariant {
        /// What did not hold.
        what: String,
    },
}

/// Result with [`CoreError`].
pub type Result<T> = std::result::Result<T, CoreError>;

impl CoreError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        CoreError::Io {
            path: path.into(),
            source,
        }
    }

    /// A broken invariant (a bug): what did not hold.
    pub fn invariant(what: impl Into<String>) -> Self {
        CoreError::Invariant { what: what.into() }
    }

    /// A configuration error on `field`.
    pub fn config(field: &'static str, problem: impl Into<String>) -> Self {
        CoreError::Config {
            field,
            problem: problem.into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::CoreError;

    #[test]
    fn a_broken_invariant_says_it_is_a_bug_and_what_did_not_hold() {
        let e = CoreError::invariant("act: a request got no output").to_string();
        assert!(
            e.contains("a request got no output") && e.contains("a bug"),
            "{e}"
        );
        // Settings errors stay named by their field.
        let c = CoreError::config("batch", "must be at least 1").to_string();
        assert!(c.contains("`batch`"), "{c}");
    }
}
