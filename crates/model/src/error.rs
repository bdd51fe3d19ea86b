//! The model crate's error type: each variant names the server, file or setting at fault
//! and, for replies a setting can fix, which setting to change.

use std::path::PathBuf;

/// Errors of the model backends.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The server rejected the request (HTTP 4xx); not retried.
    #[error("{url}: HTTP {status}: {message}{hint}")]
    Rejected {
        /// The endpoint.
        url: String,
        /// HTTP status.
        status: u16,
        /// The server's error message.
        message: String,
        /// What to change (starts with "; " when present).
        hint: String,
    },
    /// The server could not be reached or kept failing (connection errors, timeouts, 5xx)
    /// after every retry.
    #[error("{url}: gave up after {attempts} attempts: {problem} (is the server up? raise `retries` / `timeout_s` in the model config, then rerun with --resume)")]
    Unavailable {
        /// The endpoint.
        url: String,
        /// Attempts made.
        attempts: u32,
        /// The last failure.
        problem: String,
    },
    /// The reply is not a chat completion this backend understands.
    #[error("{url}: unexpected reply: {problem}")]
    BadReply {
        /// The endpoint.
        url: String,
        /// What is missing or malformed.
        problem: String,
    },
    /// A configuration value cannot be used.
    #[error("model config `{field}`: {problem}")]
    Config {
        /// The field, e.g. `top_logprobs`.
        field: &'static str,
        /// What is wrong and what to do.
        problem: String,
    },
    /// Reading a config file failed.
    #[error("{path}: {problem}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        problem: String,
    },
    /// Encoding a frame as JPEG failed.
    #[error("JPEG encoding of a {width}x{height} frame failed: {problem}")]
    Image {
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
        /// The encoder's message.
        problem: String,
    },
    /// An embedded-model checkpoint directory is missing a file or holds a bad one.
    #[error("checkpoint {path}: {problem}")]
    Checkpoint {
        /// The directory or file.
        path: PathBuf,
        /// What is wrong and what to do.
        problem: String,
    },
    /// A tensor operation of the embedded model failed (shape or dtype mismatch: a bug or a
    /// checkpoint that does not match its config).
    #[error("embedded model: {0}")]
    Tensor(String),
    /// Building, reading or applying the tokenizer failed.
    #[error("tokenizer: {0}")]
    Tokenizer(String),
    /// Training data could not be built for an episode.
    #[error("episode {episode_id}: {problem}")]
    Data {
        /// The episode.
        episode_id: String,
        /// What went wrong.
        problem: String,
    },
}

impl From<candle_core::Error> for ModelError {
    fn from(e: candle_core::Error) -> Self {
        ModelError::Tensor(e.to_string())
    }
}

/// Result with [`ModelError`].
pub type Result<T> = std::result::Result<T, ModelError>;

impl ModelError {
    /// This error as the core's model error for `call` on `episode_id`.
    pub fn into_core(self, call: &'static str, episode_id: &str) -> adanav::CoreError {
        adanav::CoreError::Model {
            call,
            episode_id: episode_id.to_string(),
            problem: self.to_string(),
            source: Some(Box::new(self)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::ModelError;

    #[test]
    fn a_model_error_crossing_into_core_keeps_itself_as_the_source() {
        let core = ModelError::Tensor("shape mismatch".into()).into_core("act", "ep-3");
        let text = core.to_string();
        assert!(
            text.contains("act") && text.contains("ep-3") && text.contains("shape mismatch"),
            "{text}"
        );
        let source = std::error::Error::source(&core).expect("the model error is kept");
        match source.downcast_ref::<ModelError>() {
            Some(ModelError::Tensor(m)) => assert_eq!(m, "shape mismatch"),
            other => panic!("{other:?}"),
        }
    }
}
