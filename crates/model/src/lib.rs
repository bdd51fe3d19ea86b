//! # adanav-model: base navigation models for AdaNav
//!
//! - [`openai`]: any OpenAI-compatible server (vLLM, SGLang, llama.cpp, Ollama) as an
//!   [`adanav::NavModel`], with NaVILA-style prompts, top-k log-probability entropy over the
//!   action phrase, retries, concurrency and throughput counters;
//! - [`parse`]: NaVILA and NaVid action-text parsers;
//! - [`features`]: the light local encoder of the UAR inputs o_t and I;
//! - [`sim_env`]: the simulator as an [`adanav::NavEnv`] / [`adanav::EnvSource`];
//! - [`budget`]: a scoring trigger's threshold at a calls budget (operating points);
//! - [`eval_run`]: the evaluation run behind `adanav eval` (records.jsonl, resume, scoring);
//! - [`oracle_reasoning`]: the diagnostic that reasons with the oracle's texts instead of
//!   the model's own (the ceiling of what reasoning can carry).
#![deny(missing_docs)]

pub mod budget;
pub mod digest;
pub mod embedded;
pub mod error;
pub mod eval_run;
pub mod features;
pub mod openai;
pub mod oracle_reasoning;
pub mod parse;
pub mod sim_env;

pub use error::{ModelError, Result};
pub use openai::{OpenAiConfig, OpenAiModel};
pub use parse::{parse_action, Fallback, ParseOutcome, ParserConfig, ParserKind};
pub use sim_env::{RgbFrame, SimEnv, SimEnvConfig, SimEnvSource};
