//! The settings of an evaluation run ([`EvalOptions`]): which episodes, where the records
//! go, the agent evaluated, how many at once, whether to resume, and the model's identity.

use std::path::PathBuf;

use crate::agent_spec::AgentSpec;

/// Settings of an evaluation run.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Episodes file.
    pub episodes: PathBuf,
    /// gt file; `None` = `<episodes stem>_gt.json.gz` beside it when that exists.
    pub gt: Option<PathBuf>,
    /// Output directory.
    pub out: PathBuf,
    /// The agent evaluated: trigger, modes, simulator settings, parse fallback, root seed.
    pub agent: AgentSpec,
    /// First N episodes of the file only.
    pub limit: Option<usize>,
    /// Episodes in flight at once.
    pub batch: usize,
    /// Skip episodes already in records.jsonl.
    pub resume: bool,
    /// What the model is (e.g. [`adanav_vla::EmbeddedModel::identity`],
    /// [`adanav_model::OpenAiConfig::identity`]): part of the run identity in `run.json`.
    pub model_id: serde_json::Value,
}

impl EvalOptions {
    /// Options evaluating `agent` on every episode of `episodes` into `out`, one episode at
    /// a time, not resuming, scored against the gt file beside the episodes when it exists;
    /// `model_id` is the model's identity ([`run_identity`]).
    pub fn new(
        episodes: PathBuf,
        out: PathBuf,
        agent: AgentSpec,
        model_id: serde_json::Value,
    ) -> EvalOptions {
        EvalOptions {
            episodes,
            gt: None,
            out,
            agent,
            limit: None,
            batch: 1,
            resume: false,
            model_id,
        }
    }
}
