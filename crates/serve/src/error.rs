//! Errors: [`ApiError`] is what a request gets back (a status and a JSON body, never a
//! crash of the server); [`ServeError`] is what the library's functions return.

use crate::protocol::{ErrorBody, ErrorDetail};

/// An error reply: an HTTP status, a stable code and a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{status} {code}: {message}")]
pub struct ApiError {
    /// HTTP status.
    pub status: u16,
    /// Machine-readable code.
    pub code: &'static str,
    /// What went wrong and what to do.
    pub message: String,
}

impl ApiError {
    /// An error with `status` and `code`.
    pub fn new(status: u16, code: &'static str, message: impl Into<String>) -> ApiError {
        ApiError {
            status,
            code,
            message: message.into(),
        }
    }

    /// 400 Bad Request.
    pub fn bad_request(code: &'static str, message: impl Into<String>) -> ApiError {
        ApiError::new(400, code, message)
    }

    /// 404 for a session id the server does not hold.
    pub fn unknown_session(id: &str) -> ApiError {
        ApiError::new(
            404,
            "unknown_session",
            format!(
                "no session `{}` (never created, deleted, or expired after idling): create one with POST /v1/sessions",
                truncate(id, 64)
            ),
        )
    }

    /// The JSON body.
    pub fn body(&self) -> ErrorBody {
        ErrorBody {
            error: ErrorDetail {
                code: self.code.to_string(),
                message: self.message.clone(),
            },
        }
    }
}

/// At most `n` characters of `s` (ids and texts from requests are echoed in messages).
pub fn truncate(s: &str, n: usize) -> String {
    match s.char_indices().nth(n) {
        Some((i, _)) => format!("{}...", &s[..i]),
        None => s.to_string(),
    }
}

/// Errors of the serve library.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ServeError {
    /// A setting cannot be used.
    #[error("{field}: {problem}")]
    Config {
        /// The setting.
        field: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// Binding or serving the socket failed.
    #[error("{addr}: {source}")]
    Io {
        /// The address or path.
        addr: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The server answered a request with an error.
    #[error("{url}: HTTP {status} {code}: {message}")]
    Api {
        /// The request URL.
        url: String,
        /// HTTP status.
        status: u16,
        /// The error's code.
        code: String,
        /// The error's message.
        message: String,
    },
    /// The server could not be reached or answered something unreadable.
    #[error("{url}: {problem}")]
    Http {
        /// The request URL.
        url: String,
        /// What went wrong.
        problem: String,
    },
    /// The rosbridge peer broke the protocol or the connection.
    #[error("rosbridge {url}: {problem}")]
    Rosbridge {
        /// The WebSocket URL.
        url: String,
        /// What went wrong.
        problem: String,
    },
    /// The agent loop, the model or an env failed.
    #[error(transparent)]
    Core(#[from] adanav::CoreError),
    /// An evaluation-side step (records, scoring) failed.
    #[error(transparent)]
    Eval(#[from] adanav_run::EvalRunError),
}

/// Result with [`ServeError`].
pub type Result<T> = std::result::Result<T, ServeError>;
