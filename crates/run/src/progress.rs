//! What an evaluation run reports while it goes: episodes finished, and notes that are not
//! errors (a resumed run's first line, a refused setting's fallback).

/// What an evaluation run reports while it goes (its `Display` is the line the CLI prints).
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum EvalProgress {
    /// Episodes finished: `done` of `total` in the selection, `skipped` of them already in
    /// the records when the run started, after `wall_s` seconds of this call.
    Episodes {
        /// Finished episodes (including the skipped ones).
        done: usize,
        /// Episodes selected.
        total: usize,
        /// Episodes already in the records.
        skipped: usize,
        /// Seconds since this call started its episodes.
        wall_s: f64,
    },
    /// Something the user should know that is not an error.
    Note(String),
}

impl std::fmt::Display for EvalProgress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            EvalProgress::Episodes {
                done,
                total,
                skipped,
                wall_s,
            } => write!(
                f,
                "{done}/{total} episodes ({skipped} skipped), {wall_s:.1} s"
            ),
            EvalProgress::Note(s) => f.write_str(s),
        }
    }
}
