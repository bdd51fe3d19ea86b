//! Settings of the OpenAI-compatible backend, read from a TOML file (`configs/openai.toml`
//! ships every default written out); a file may name only what it changes.
//!
//! Prompts are templates. Placeholders: `{instruction}`; `{reasoning}` (every reasoning
//! text of the episode so far, each rendered with `reasoning_item` and joined by newlines;
//! empty before the first one: the paper's r_<=t); `{mode}` (reasoning prompts); and the
//! image markers `{history}` (the sampled history frames, `history_frames` image parts) and
//! `{current}` (one image part, the current frame). Text between markers becomes text parts,
//! so images sit exactly where the template puts them.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{ModelError, Result};
use crate::parse::ParserConfig;

/// NaVILA's navigation prompt with the AdaNav reasoning slot.
pub const DEFAULT_ACTION_PROMPT: &str = "Imagine you are a robot programmed for navigation tasks. You have been given a video of historical observations {history}, and current observation {current}. Your assigned task is: \"{instruction}\"\n{reasoning}Analyze this series of images to decide your next action, which could be turning left or right by a specific degree, moving forward a certain distance, or stop if the task is completed. Answer in the form \"The next action is ...\".";

/// Description mode (AdaNav: where the agent is, what it sees).
pub const DEFAULT_DESCRIPTION_PROMPT: &str = "Imagine you are a robot programmed for navigation tasks. You have been given a video of historical observations {history}, and current observation {current}. Your assigned task is: \"{instruction}\"\n{reasoning}Describe where you are now: the room you are in and the landmarks you see, with their directions relative to you.";

/// Summary mode (AdaNav: which parts of the instruction are done, what comes next).
pub const DEFAULT_SUMMARY_PROMPT: &str = "Imagine you are a robot programmed for navigation tasks. You have been given a video of historical observations {history}, and current observation {current}. Your assigned task is: \"{instruction}\"\n{reasoning}Summarise your progress: which parts of the instruction you have completed and which part comes next.";

/// Error-correction mode (AdaNav: off course or not, and how to recover).
pub const DEFAULT_ERROR_CORRECTION_PROMPT: &str = "Imagine you are a robot programmed for navigation tasks. You have been given a video of historical observations {history}, and current observation {current}. Your assigned task is: \"{instruction}\"\n{reasoning}Check whether you have gone off course. If you have, explain how to get back on the path described by the instruction.";

/// The paper's generic control prompt.
pub const DEFAULT_GENERIC_PROMPT: &str = "Imagine you are a robot programmed for navigation tasks. You have been given a video of historical observations {history}, and current observation {current}. Your assigned task is: \"{instruction}\"\n{reasoning}Perform some analysis based on the past trajectory.";

/// Prompt templates, one per call kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Prompts {
    /// The action prompt (default: NaVILA's).
    pub action: String,
    /// Description-mode reasoning prompt.
    pub description: String,
    /// Summary-mode reasoning prompt.
    pub summary: String,
    /// Error-correction-mode reasoning prompt.
    pub error_correction: String,
    /// Generic control prompt.
    pub generic: String,
    /// How one past reasoning text is rendered into `{reasoning}` (placeholders `{mode}`,
    /// `{text}`; default: "Your earlier {mode} reasoning: {text}\n").
    pub reasoning_item: String,
}

impl Default for Prompts {
    fn default() -> Self {
        Prompts {
            action: DEFAULT_ACTION_PROMPT.to_string(),
            description: DEFAULT_DESCRIPTION_PROMPT.to_string(),
            summary: DEFAULT_SUMMARY_PROMPT.to_string(),
            error_correction: DEFAULT_ERROR_CORRECTION_PROMPT.to_string(),
            generic: DEFAULT_GENERIC_PROMPT.to_string(),
            reasoning_item: "Your earlier {mode} reasoning: {text}\n".to_string(),
        }
    }
}

/// The OpenAI-compatible backend.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OpenAiConfig {
    /// Base URLs ending in `/v1`, round-robin per request; plain `http://` only (no TLS)
    /// (default: ["http://127.0.0.1:8000/v1"]; `--base-url` replaces the list).
    pub base_urls: Vec<String>,
    /// Served model name sent as `model` (default: "navila"; `--model-name` replaces it).
    pub model_name: String,
    /// Environment variable holding the API key sent as a Bearer token; empty = none
    /// (default: "").
    pub api_key_env: String,
    /// `top_logprobs` per generated token: 0..=20 on most servers, -1 = the whole
    /// vocabulary (vLLM with `--max-logprobs -1`) (default: 20).
    pub top_logprobs: i32,
    /// Vocabulary size V of the served model, for the entropy upper bound (default: 151936,
    /// Qwen2's; NaVILA's LLaMA-3 is 128256).
    pub vocab_size: usize,
    /// `max_tokens` of action calls (default: 32).
    pub action_max_tokens: u32,
    /// `max_tokens` of reasoning calls (default: 160).
    pub reasoning_max_tokens: u32,
    /// Sampling temperature (default: 0.0, greedy as NaVILA).
    pub temperature: f64,
    /// Sent as `seed` (derived per episode and call) when true (default: true).
    pub send_seed: bool,
    /// History frames sampled into `{history}` (default: 7, NaVILA).
    pub history_frames: usize,
    /// JPEG quality 1..=100 of the image parts (default: 90).
    pub jpeg_quality: u8,
    /// Whole-request timeout, seconds (default: 120).
    pub timeout_s: f64,
    /// Connect timeout, seconds (default: 5).
    pub connect_timeout_s: f64,
    /// Retries after the first attempt on connection errors, timeouts and 5xx (default: 6).
    pub retries: u32,
    /// First backoff, milliseconds; doubles per retry (default: 250).
    pub backoff_initial_ms: u64,
    /// Backoff cap, milliseconds (default: 8000).
    pub backoff_max_ms: u64,
    /// Requests in flight at once over all base URLs (default: 8).
    pub concurrency: usize,
    /// Action-text parser.
    pub parser: ParserConfig,
    /// Prompt templates.
    pub prompts: Prompts,
}

impl Default for OpenAiConfig {
    fn default() -> Self {
        OpenAiConfig {
            base_urls: vec!["http://127.0.0.1:8000/v1".to_string()],
            model_name: "navila".to_string(),
            api_key_env: String::new(),
            top_logprobs: 20,
            vocab_size: 151_936,
            action_max_tokens: 32,
            reasoning_max_tokens: 160,
            temperature: 0.0,
            send_seed: true,
            history_frames: 7,
            jpeg_quality: 90,
            timeout_s: 120.0,
            connect_timeout_s: 5.0,
            retries: 6,
            backoff_initial_ms: 250,
            backoff_max_ms: 8000,
            concurrency: 8,
            parser: ParserConfig::default(),
            prompts: Prompts::default(),
        }
    }
}

impl OpenAiConfig {
    /// What this backend is, for run identities (`adanav_run::run_identity`): the served
    /// model and every setting that changes its replies. Not the server URLs, timeouts,
    /// retries or concurrency: a run may be resumed against the same model served elsewhere.
    pub fn identity(&self) -> serde_json::Value {
        serde_json::json!({
            "kind": "openai",
            "model_name": self.model_name,
            "top_logprobs": self.top_logprobs,
            "vocab_size": self.vocab_size,
            "action_max_tokens": self.action_max_tokens,
            "reasoning_max_tokens": self.reasoning_max_tokens,
            "temperature": self.temperature,
            "send_seed": self.send_seed,
            "history_frames": self.history_frames,
            "jpeg_quality": self.jpeg_quality,
            "parser": format!("{:?}", self.parser),
        })
    }

    /// Reads a TOML config; missing fields take their defaults.
    pub fn from_file(path: &Path) -> Result<OpenAiConfig> {
        let text = std::fs::read_to_string(path).map_err(|e| ModelError::File {
            path: path.to_path_buf(),
            problem: e.to_string(),
        })?;
        let cfg: OpenAiConfig = toml::from_str(&text).map_err(|e| ModelError::File {
            path: path.to_path_buf(),
            problem: format!("not a valid model config: {e}"),
        })?;
        Ok(cfg)
    }

    /// Checks the values the backend relies on; the error names the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &'static str, problem: String| Err(ModelError::Config { field, problem });
        if self.base_urls.is_empty() {
            return bad("base_urls", "give at least one `--base-url`".into());
        }
        for u in &self.base_urls {
            if !u.starts_with("http://") {
                return bad(
                    "base_urls",
                    format!("`{u}`: only plain http:// URLs are supported (no TLS); put a local proxy in front of an https endpoint"),
                );
            }
        }
        if self.model_name.is_empty() {
            return bad(
                "model_name",
                "set `--model-name` to the served model's name".into(),
            );
        }
        if self.top_logprobs < -1 {
            return bad(
                "top_logprobs",
                format!(
                    "{}: use 0..=20, or -1 for the whole vocabulary",
                    self.top_logprobs
                ),
            );
        }
        if self.vocab_size == 0 {
            return bad(
                "vocab_size",
                "must be the model's vocabulary size (> 0)".into(),
            );
        }
        if self.concurrency == 0 {
            return bad("concurrency", "must be at least 1".into());
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return bad(
                "jpeg_quality",
                format!("{}: must be 1..=100", self.jpeg_quality),
            );
        }
        if !(self.timeout_s > 0.0 && self.connect_timeout_s > 0.0) {
            return bad("timeout_s", "timeouts must be > 0 seconds".into());
        }
        if !(self.parser.turn_angle_deg > 0.0 && self.parser.forward_step_cm > 0.0) {
            return bad(
                "parser",
                "turn_angle_deg and forward_step_cm must be > 0".into(),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_config_equals_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/openai.toml");
        let cfg = OpenAiConfig::from_file(&path).unwrap();
        assert_eq!(cfg, OpenAiConfig::default());
        assert!(cfg.validate().is_ok());
    }

    #[test]
    fn partial_files_and_validation() {
        let c: OpenAiConfig =
            toml::from_str("top_logprobs = 5\n[parser]\nkind = \"navid\"").unwrap();
        assert_eq!(c.top_logprobs, 5);
        assert_eq!(c.history_frames, 7);
        let bad = OpenAiConfig {
            base_urls: vec!["https://x/v1".into()],
            ..OpenAiConfig::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("base_urls"));
        assert!(toml::from_str::<OpenAiConfig>("top_logprob = 5").is_err());
    }
}
