//! The HTTP client of the native API (blocking, plain HTTP): what `adanav sim-robot`,
//! `adanav robot --server` and the tests talk to a server with.

use std::time::Duration;

use crate::error::{Result, ServeError};
use crate::protocol::{
    CreateSession, ErrorBody, ServerInfo, SessionCreated, SessionState, StepReply,
};

/// A client of one server.
#[derive(Debug, Clone)]
pub struct NavClient {
    agent: ureq::Agent,
    base: String,
    token: Option<String>,
}

impl NavClient {
    /// A client of the server at `base` (e.g. `http://127.0.0.1:8080`), sending `token` as
    /// a bearer token when given; `timeout` bounds each request.
    pub fn new(base: &str, token: Option<String>, timeout: Duration) -> NavClient {
        let config = ureq::Agent::config_builder()
            .timeout_global(Some(timeout))
            .http_status_as_error(false)
            .build();
        NavClient {
            agent: config.into(),
            base: base.trim_end_matches('/').to_string(),
            token,
        }
    }

    /// The server's base URL.
    pub fn base(&self) -> &str {
        &self.base
    }

    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    fn read<T: serde::de::DeserializeOwned>(
        url: &str,
        resp: std::result::Result<ureq::http::Response<ureq::Body>, ureq::Error>,
    ) -> Result<T> {
        let mut resp = resp.map_err(|e| ServeError::Http {
            url: url.to_string(),
            problem: e.to_string(),
        })?;
        let status = resp.status().as_u16();
        let text = resp
            .body_mut()
            .with_config()
            .limit(64 << 20)
            .read_to_string()
            .map_err(|e| ServeError::Http {
                url: url.to_string(),
                problem: format!("HTTP {status}, reading the body: {e}"),
            })?;
        if status >= 400 {
            let (code, message) = match serde_json::from_str::<ErrorBody>(&text) {
                Ok(b) => (b.error.code, b.error.message),
                Err(_) => ("http".to_string(), text.chars().take(300).collect()),
            };
            return Err(ServeError::Api {
                url: url.to_string(),
                status,
                code,
                message,
            });
        }
        serde_json::from_str(&text).map_err(|e| ServeError::Http {
            url: url.to_string(),
            problem: format!(
                "unexpected reply ({e}): {}",
                text.chars().take(300).collect::<String>()
            ),
        })
    }

    fn auth<B>(&self, r: ureq::RequestBuilder<B>) -> ureq::RequestBuilder<B> {
        match &self.token {
            Some(t) => r.header("Authorization", format!("Bearer {t}")),
            None => r,
        }
    }

    /// `GET /v1/info`.
    pub fn info(&self) -> Result<ServerInfo> {
        let url = self.url("/v1/info");
        Self::read(&url, self.auth(self.agent.get(&url)).call())
    }

    /// `POST /v1/sessions`.
    pub fn create(&self, req: &CreateSession) -> Result<SessionCreated> {
        let url = self.url("/v1/sessions");
        Self::read(&url, self.auth(self.agent.post(&url)).send_json(req))
    }

    /// `POST /v1/sessions/{id}/step` with an encoded frame as the raw body.
    pub fn step(&self, id: &str, frame: &[u8], content_type: &str) -> Result<StepReply> {
        let url = self.url(&format!("/v1/sessions/{id}/step"));
        Self::read(
            &url,
            self.auth(self.agent.post(&url))
                .header("Content-Type", content_type)
                .send(frame),
        )
    }

    /// `GET /v1/sessions/{id}`.
    pub fn state(&self, id: &str) -> Result<SessionState> {
        let url = self.url(&format!("/v1/sessions/{id}"));
        Self::read(&url, self.auth(self.agent.get(&url)).call())
    }

    /// `DELETE /v1/sessions/{id}`.
    pub fn delete(&self, id: &str) -> Result<()> {
        let url = self.url(&format!("/v1/sessions/{id}"));
        let _: serde_json::Value = Self::read(&url, self.auth(self.agent.delete(&url)).call())?;
        Ok(())
    }

    /// `GET /healthz`.
    pub fn healthz(&self) -> Result<()> {
        let url = self.url("/healthz");
        let _: serde_json::Value = Self::read(&url, self.agent.get(&url).call())?;
        Ok(())
    }
}
