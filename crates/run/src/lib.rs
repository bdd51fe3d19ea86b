//! # adanav-run: the evaluation runner of AdaNav
//!
//! The orchestration that `adanav eval`, the study, the server's closed-loop tests and the
//! Python package share, over any backend (`adanav-model`'s OpenAI-compatible one,
//! `adanav-vla`'s embedded VLA, a Python model):
//! - [`eval_run`]: an evaluation run: records appended as episodes end, resume, scoring,
//!   over the agent of [`agent_spec`] with the settings of [`options`]; beside it the
//!   run's files: [`records`] (records.jsonl), [`identity`] (run.json, versioned),
//!   [`throughput`] (throughput.json), its [`progress`] events and its [`error`]s;
//! - [`budget`]: a scoring trigger's threshold at a calls budget (operating points);
//! - [`oracle_reasoning`]: the diagnostic that reasons with the oracle's texts instead of
//!   the model's own (the ceiling of what reasoning can carry).
#![deny(missing_docs)]

pub mod agent_spec;
pub mod budget;
pub mod error;
pub mod eval_run;
pub mod identity;
pub mod options;
pub mod oracle_reasoning;
pub mod progress;
pub mod records;
pub mod throughput;

pub use agent_spec::{build_trigger, AgentSpec, LearnedPolicy, Reasoning};
pub use error::{EvalRunError, RESUME_HINT};
pub use eval_run::{run_eval, run_eval_in, EvalSummary};
pub use identity::{run_identity, RUN_FILE, RUN_IDENTITY_VERSION};
pub use options::EvalOptions;
pub use progress::EvalProgress;
pub use records::{default_gt_path, read_records, record_trajectories};
pub use throughput::{write_throughput, StepThroughput, Throughput};
