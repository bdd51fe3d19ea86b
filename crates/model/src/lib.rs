//! # adanav-model: the model backends of AdaNav
//!
//! What every base model shares, and the OpenAI-compatible backend:
//! - [`openai`]: any OpenAI-compatible server (vLLM, SGLang, llama.cpp, Ollama) as an
//!   [`adanav::NavModel`], with NaVILA-style prompts, top-k log-probability entropy over the
//!   action phrase, retries, concurrency and throughput counters;
//! - [`parse`]: NaVILA and NaVid action-text parsers;
//! - [`features`]: the light local encoder of the UAR inputs o_t and I;
//! - [`sim_env`]: the observation every backend reads ([`RgbFrame`]) and the simulator as an
//!   [`adanav::NavEnv`] / [`adanav::EnvSource`];
//! - [`digest`]: content digests for run identities;
//! - [`error`]: the backends' error type.
//!
//! The embedded VLA is the crate `adanav-vla`; the evaluation runner that drives any
//! backend (records, resume, scoring) is `adanav-run`.
#![deny(missing_docs)]

pub mod digest;
pub mod error;
pub mod features;
pub mod openai;
pub mod parse;
pub mod sim_env;

pub use error::{ModelError, Result};
pub use openai::{OpenAiConfig, OpenAiModel};
pub use parse::{parse_action, Fallback, ParseOutcome, ParserConfig, ParserKind};
pub use sim_env::{RgbFrame, SimEnv, SimEnvConfig, SimEnvSource};
