//! # adanav-run: the evaluation runner of AdaNav
//!
//! The orchestration that `adanav eval`, the study, the server's closed-loop tests and the
//! Python package share, over any backend (`adanav-model`'s OpenAI-compatible one,
//! `adanav-vla`'s embedded VLA, a Python model):
//! - [`eval_run`]: an evaluation run (records.jsonl appended as episodes end, resume, the
//!   versioned run identity, scoring, throughput) and the agent spec it evaluates;
//! - [`budget`]: a scoring trigger's threshold at a calls budget (operating points);
//! - [`oracle_reasoning`]: the diagnostic that reasons with the oracle's texts instead of
//!   the model's own (the ceiling of what reasoning can carry).
#![deny(missing_docs)]

pub mod budget;
pub mod eval_run;
pub mod oracle_reasoning;
