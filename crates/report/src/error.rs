//! Errors of the report crate: each names the file, episode or input at fault and says
//! what to do about it.

use std::path::PathBuf;

use adanav_sim::SimError;

/// Result with [`ReportError`].
pub type Result<T> = std::result::Result<T, ReportError>;

/// Everything that can go wrong while building a report.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A record has no metrics but the analysis needs its success.
    #[error(
        "episode {episode_id:?} has no metrics ({what} needs each episode's success): score \
         the records first (`adanav score`) or drop unscored episodes"
    )]
    Unscored {
        /// The episode.
        episode_id: String,
        /// The analysis that needed the metrics.
        what: &'static str,
    },
    /// An episode of the analysed variant is missing from the reference (base) variant.
    #[error(
        "episode {episode_id:?} is in the {variant} records but not in the base records: \
         run both variants on the same episodes"
    )]
    MissingInBase {
        /// The episode.
        episode_id: String,
        /// What the analysed records are (e.g. "variant").
        variant: &'static str,
    },
    /// An argument is out of range or an input set is empty.
    #[error("invalid {what}: {problem}")]
    Invalid {
        /// The argument or input.
        what: &'static str,
        /// What is wrong and what is allowed.
        problem: String,
    },
    /// Reading a file failed.
    #[error("cannot read {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file could not be parsed or a value could not be encoded.
    #[error("JSON error in {}: {detail}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        detail: String,
    },
    /// Drawing a plot or a GIF frame failed.
    #[error("cannot draw {}: {detail}", path.display())]
    Draw {
        /// The file being drawn.
        path: PathBuf,
        /// The drawing backend's message.
        detail: String,
    },
    /// Encoding an image failed.
    #[error("cannot encode {}: {detail}", path.display())]
    Encode {
        /// The file being encoded.
        path: PathBuf,
        /// The encoder's message.
        detail: String,
    },
    /// The shipped font could not be registered (the asset is corrupt).
    #[error("the shipped font crates/report/assets/DejaVuSans.ttf is not a valid TrueType font")]
    Font,
    /// The simulator failed (writing a file atomically, rendering a frame).
    #[error("{what}: {source}")]
    Sim {
        /// What was being done.
        what: String,
        /// The simulator's error (it names the file or field).
        #[source]
        source: SimError,
    },
}

impl ReportError {
    /// Wrap a simulator error with what was being done.
    pub fn sim(what: impl Into<String>, source: SimError) -> ReportError {
        ReportError::Sim {
            what: what.into(),
            source,
        }
    }
}
