//! The evaluation run behind `adanav eval`: the core agent loop over an episodes file with
//! continuous batching (`--batch` slots; a slot whose episode ends starts the next episode
//! at once), a heuristic reasoning trigger (none / always / every N decision steps), one
//! [`EpisodeRecord`] per finished episode appended to `DIR/records.jsonl` (one line written
//! and synced per episode, the moment it ends), `--resume` skipping the ids already there,
//! then scoring with adanav-eval (geodesic distance on the generated scenes) into
//! `DIR/metrics.json`, and throughput counters into `DIR/throughput.json`.
//!
//! A crash or a server that stays down loses only the episodes still running (each record
//! is written when its episode ends, through `Agent::run_stream`); rerunning with
//! `--resume` continues.

use std::collections::HashSet;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use adanav::{
    Agent, AgentConfig, EnvSource, ModeSet, ModeSetKind, NavEnv, NavModel, PriorConfig, Trigger,
    TriggerConfig, TriggerKind, UarBlock,
};
use adanav_eval::{EpisodeRecord, ScoreConfig, ScoreReport, Trajectories, TrajectoryEntry};
use adanav_sim::{Action, EpisodeFile};
use serde::Serialize;

use adanav_model::openai::ClientStats;
use adanav_model::sim_env::{RgbFrame, SimEnvConfig, SimEnvSource};

/// When the agent reasons.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reasoning {
    /// Never.
    None,
    /// At every decision step.
    Always,
    /// Every N decision steps, starting at the first.
    Every(u32),
    /// At each decision step with this probability (the "random, matched rate" baseline).
    Random(f64),
}

impl std::str::FromStr for Reasoning {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Reasoning::None),
            "always" => Ok(Reasoning::Always),
            _ => {
                if let Some(r) = s.strip_prefix("random-") {
                    return r
                        .parse::<f64>()
                        .ok()
                        .filter(|r| (0.0..=1.0).contains(r))
                        .map(Reasoning::Random)
                        .ok_or_else(|| format!("`{s}`: random-P needs P in [0, 1]"));
                }
                s.strip_prefix("every-")
                    .and_then(|n| n.parse::<u32>().ok())
                    .filter(|n| *n >= 1)
                    .map(Reasoning::Every)
                    .ok_or_else(|| format!("`{s}`: use none, always, every-N (N >= 1) or random-P"))
            }
        }
    }
}

/// A lambda-based reasoning trigger for evaluation (AdaNav Eq. 9 with a fixed lambda):
/// `prior_only` ("w/o RL", lambda 1), `learned_only` ("w/o HP", lambda 0) or `ada_nav`
/// (lambda = the training schedule's final value), with the trained UAR block and the
/// calibrated prior.
#[derive(Debug, Clone)]
pub struct LearnedPolicy {
    /// Trigger kind: `PriorOnly`, `LearnedOnly` or `AdaNav`.
    pub kind: TriggerKind,
    /// The trained UAR block (required unless `PriorOnly`).
    pub uar: Option<UarBlock>,
    /// The prior, tau0 calibrated.
    pub prior: PriorConfig,
    /// lambda of `AdaNav`.
    pub lambda: f64,
    /// The history features the block was trained with (the training run's
    /// `agent.history`; the default for the prior alone).
    pub history: adanav::HistoryConfig,
    /// A budget operating point: reason when p_final's reasoning mass reaches it
    /// ([`adanav::Trigger::threshold`]); `None` is the paper's argmax.
    pub threshold: Option<f64>,
}

impl LearnedPolicy {
    /// The trained policy of an `adanav train` run directory as a trigger of `kind`, with
    /// the modes it was trained with: its block, prior, history features and lambda where
    /// training stopped (0 at the end of an annealed run). The one loader of a trained run
    /// (CLI, study, Python).
    pub fn from_run(
        dir: &Path,
        kind: TriggerKind,
    ) -> Result<(LearnedPolicy, ModeSetKind), EvalRunError> {
        let meta = adanav::checkpoint::load_meta(dir)?.ok_or_else(|| {
            file_err(
                &dir.join(adanav::checkpoint::CHECKPOINT_FILE),
                "missing: this is not a training run (train one with adanav train --out)",
            )
        })?;
        let uar = UarBlock::load(&dir.join(&meta.uar_file), meta.dims)?;
        let lambda = adanav::schedule::lambda_at(
            &meta.config.schedule,
            meta.iterations_done,
            meta.config.iterations,
        );
        Ok((
            LearnedPolicy {
                kind,
                uar: Some(uar),
                prior: meta.config.prior,
                lambda,
                history: meta.config.agent.history,
                threshold: None,
            },
            meta.config.modes,
        ))
    }

    /// The prior alone ("w/o RL") with a calibrated `prior`.
    pub fn prior_only(prior: PriorConfig) -> LearnedPolicy {
        LearnedPolicy {
            kind: TriggerKind::PriorOnly,
            uar: None,
            prior,
            lambda: 1.0,
            history: adanav::HistoryConfig::default(),
            threshold: None,
        }
    }
}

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

/// File in the output directory naming what produced its records.
pub const RUN_FILE: &str = "run.json";

/// Version of the run identity written to [`RUN_FILE`]. Version 1 (no `version` key) held
/// the simulator settings as one debug string, so any new field broke every resume; version
/// 2 holds them field by field, and a field missing from an older file counts as its
/// default, so a setting added with a default keeps old runs resumable.
pub const RUN_IDENTITY_VERSION: u64 = 2;

/// What produced a run's records: the model, the trigger (with the UAR block's weights
/// digest), the modes, seed, fallback, simulator settings and episodes file. Written to
/// [`RUN_FILE`] when a run starts and compared on `--resume`, so records of one model or
/// trigger are never continued, or scored, with another's. `limit` and `batch` are not
/// part of it: a run may be extended or continued with another batch size.
pub fn run_identity(opts: &EvalOptions) -> Result<serde_json::Value, EvalRunError> {
    identity_v2(identity_common(opts)?, opts)
}

/// Version 2 over the shared fields.
fn identity_v2(
    mut v: serde_json::Value,
    opts: &EvalOptions,
) -> Result<serde_json::Value, EvalRunError> {
    v["version"] = serde_json::json!(RUN_IDENTITY_VERSION);
    v["sim"] = serde_json::to_value(opts.agent.sim).map_err(|e| file_err(&opts.out, e))?;
    Ok(v)
}

/// The identity as version 1 wrote it (the simulator settings as a debug string): runs
/// started before version 2 are checked against it on resume.
fn identity_v1(mut v: serde_json::Value, opts: &EvalOptions) -> serde_json::Value {
    v["sim"] = serde_json::json!(format!("{:?}", opts.agent.sim));
    v
}

/// The fields every version shares.
fn identity_common(opts: &EvalOptions) -> Result<serde_json::Value, EvalRunError> {
    let policy = match &opts.agent.policy {
        None => serde_json::Value::Null,
        Some(p) => {
            let uar = match &p.uar {
                None => None,
                Some(u) => Some(
                    adanav_model::digest::tensors_digest(&u.tensors())
                        .map_err(|e| file_err(&opts.out, format!("UAR digest: {e}")))?,
                ),
            };
            let mut v = serde_json::json!({
                "kind": format!("{:?}", p.kind),
                "lambda": p.lambda,
                "prior": format!("{:?}", p.prior),
                "uar": uar,
            });
            // Written only when not the defaults, so that earlier runs' identities stand.
            if let Some(t) = p.threshold {
                v["threshold"] = serde_json::json!(t);
            }
            if p.history != adanav::HistoryConfig::default() {
                v["history"] = serde_json::json!(format!("{:?}", p.history));
            }
            v
        }
    };
    // The file's content, not its spelling: a resumed run may name it by another path.
    let episodes = std::fs::read(&opts.episodes)
        .map(|b| {
            let mut d = adanav_model::digest::Digest::default();
            d.update(&b);
            d.hex()
        })
        .map_err(|e| file_err(&opts.episodes, e))?;
    Ok(serde_json::json!({
        "model": opts.model_id,
        "episodes_digest": episodes,
        "reasoning": format!("{:?}", opts.agent.reasoning),
        "modes": format!("{:?}", opts.agent.modes),
        "seed": opts.agent.seed,
        "parse_fallback": format!("{:?}", opts.agent.parse_fallback),
        "policy": policy,
    }))
}

/// An older file's simulator settings with every field it lacks at its default (a setting
/// added since it was written).
fn with_sim_defaults(old: &mut serde_json::Value) {
    fn fill(old: &mut serde_json::Value, default: &serde_json::Value) {
        if let (Some(o), Some(d)) = (old.as_object_mut(), default.as_object()) {
            for (k, dv) in d {
                match o.get_mut(k) {
                    Some(ov) => fill(ov, dv),
                    None => {
                        o.insert(k.clone(), dv.clone());
                    }
                }
            }
        }
    }
    if let (Some(sim), Ok(default)) = (
        old.get_mut("sim"),
        serde_json::to_value(SimEnvConfig::default()),
    ) {
        fill(sim, &default);
    }
}

/// Checks `dir`'s [`RUN_FILE`] against the run's identity before records are added, or
/// writes it when the run is new. Errors name the fields that differ.
fn check_run_identity(
    dir: &Path,
    opts: &EvalOptions,
    have_records: bool,
    mut progress: impl FnMut(&EvalProgress),
) -> Result<(), EvalRunError> {
    let path = dir.join(RUN_FILE);
    // The episodes file and the UAR weights are digested once, for either version.
    let common = identity_common(opts)?;
    let identity = identity_v2(common.clone(), opts)?;
    if have_records {
        match std::fs::read_to_string(&path) {
            Ok(text) => {
                let mut old: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
                    file_err(
                        &path,
                        format!("unreadable ({e}): delete it to resume anyway"),
                    )
                })?;
                let want = match old.get("version").and_then(|v| v.as_u64()) {
                    None => identity_v1(common, opts),
                    Some(RUN_IDENTITY_VERSION) => {
                        with_sim_defaults(&mut old);
                        identity
                    }
                    Some(v) => {
                        return Err(file_err(
                            &path,
                            format!(
                                "run identity version {v}, written by a newer adanav (this one writes {RUN_IDENTITY_VERSION}): resume with that version"
                            ),
                        ))
                    }
                };
                if old != want {
                    let keys: Vec<String> = match (old.as_object(), want.as_object()) {
                        (Some(a), Some(b)) => b
                            .iter()
                            .filter(|(k, v)| a.get(*k) != Some(*v))
                            .map(|(k, _)| k.clone())
                            .chain(a.keys().filter(|k| !b.contains_key(*k)).cloned())
                            .collect(),
                        _ => vec!["(whole file)".to_string()],
                    };
                    return Err(file_err(
                        &path,
                        format!(
                            "the records here were produced by another run ({} differ{}): \
                             choose another --out, or delete the directory to start over",
                            keys.join(", "),
                            if keys.len() == 1 { "s" } else { "" }
                        ),
                    ));
                }
                // An older file stays as written: the records are still that run's.
                return Ok(());
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                // Records from before run identities were written: resume unchecked.
                progress(&EvalProgress::Note(format!(
                    "{} is missing (records from an older version): resuming unchecked",
                    path.display()
                )));
            }
            Err(e) => return Err(file_err(&path, e)),
        }
    }
    let json = serde_json::to_string_pretty(&identity).map_err(|e| file_err(&path, e))?;
    adanav_sim::write_atomic(&path, json.as_bytes()).map_err(|e| file_err(&path, e))
}

/// What an evaluation run reports while it goes (its `Display` is the line the CLI prints).
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum EvalProgress {
    /// Episodes finished: `done` of `total` in the selection, `skipped` of them already in
    /// the records when the run started, after `wall_s` seconds of this call.
    Episodes {
        /// Finished episodes (including the skipped ones).
        done: usize,
        /// Episodes selected.
        total: usize,
        /// Episodes already in the records.
        skipped: usize,
        /// Seconds since this call started its episodes.
        wall_s: f64,
    },
    /// Something the user should know that is not an error.
    Note(String),
}

impl std::fmt::Display for EvalProgress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            EvalProgress::Episodes {
                done,
                total,
                skipped,
                wall_s,
            } => write!(
                f,
                "{done}/{total} episodes ({skipped} skipped), {wall_s:.1} s"
            ),
            EvalProgress::Note(s) => f.write_str(s),
        }
    }
}

/// Errors of an evaluation run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvalRunError {
    /// The agent loop, an env or the model failed.
    #[error(transparent)]
    Core(#[from] adanav::CoreError),
    /// Scoring failed.
    #[error("scoring: {0}")]
    Score(#[from] adanav_eval::EvalError),
    /// A file could not be read or written.
    #[error("{path}: {problem}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong and what to do.
        problem: String,
    },
    /// Appending a finished episode's record failed mid-run (a full disk, a quota): the
    /// records before it are intact and nothing of this one was kept.
    #[error("{path}: writing a record failed: {source} (the records before it are kept)")]
    Write {
        /// The records file.
        path: PathBuf,
        /// The failed write.
        #[source]
        source: std::io::Error,
    },
}

/// What a front end appends to a failure that rerunning with `--resume` continues.
pub const RESUME_HINT: &str = " (rerun with --resume to continue)";

impl EvalRunError {
    /// Whether rerunning with `--resume` can continue where this failure stopped: a failed
    /// model call (a server down, a timeout) or record write (a full disk) mid-run. Not a
    /// refused input or resume, nor an episode the env refuses (rerunning meets it again).
    pub fn resumable(&self) -> bool {
        match self {
            EvalRunError::Write { .. } => true,
            EvalRunError::Core(e) => matches!(e, adanav::CoreError::Model { .. }),
            _ => false,
        }
    }

    /// The hint a front end appends to this failure: [`RESUME_HINT`] where resuming helps.
    pub fn resume_hint(&self) -> &'static str {
        if self.resumable() {
            RESUME_HINT
        } else {
            ""
        }
    }
}

fn file_err(path: &Path, problem: impl std::fmt::Display) -> EvalRunError {
    EvalRunError::File {
        path: path.to_path_buf(),
        problem: problem.to_string(),
    }
}

/// What a run produced.
#[derive(Debug)]
pub struct EvalSummary {
    /// Episodes run now.
    pub ran: usize,
    /// Episodes skipped because records.jsonl had them.
    pub skipped: usize,
    /// Wall time of this run's episodes, seconds.
    pub wall_s: f64,
    /// The score over every selected episode in records.jsonl (`None` without a gt file).
    pub report: Option<ScoreReport>,
    /// Parse failures over the records.
    pub parse_failures: u64,
    /// Mean share of the `batch` slots that held a running episode per env step of this
    /// run ([`adanav::StreamStats::occupancy`]; 0 when nothing ran).
    pub slot_occupancy: f64,
}

/// Rollout throughput of an in-process model (the embedded VLA), from the records of a
/// run that was not resumed (`records`) and its wall time.
#[derive(Debug, Clone, Serialize)]
pub struct StepThroughput {
    /// Episodes.
    pub episodes: usize,
    /// Wall time, seconds.
    pub wall_s: f64,
    /// Env steps taken (primitives, STOP included).
    pub env_steps: u64,
    /// Model decisions (agent steps).
    pub decisions: u64,
    /// Env steps per second over the run.
    pub env_steps_per_s: f64,
    /// Decisions per second over the run.
    pub decisions_per_s: f64,
    /// Reasoning calls.
    pub reasoning_calls: u64,
    /// Mean model time of a decision without reasoning (one action call), milliseconds.
    pub action_step_ms: f64,
    /// Mean model time of a decision with reasoning (action + reasoning + action), ms.
    pub reasoning_step_ms: f64,
    /// Mean tokens decoded by an action call.
    pub action_tokens_per_call: f64,
    /// Mean tokens decoded by a reasoning call.
    pub reasoning_tokens_per_call: f64,
    /// Mean share of the batch slots busy per env step (from [`EvalSummary`]; `None` when
    /// not known, e.g. throughput rebuilt from records alone).
    pub slot_occupancy: Option<f64>,
}

impl StepThroughput {
    /// Counts over `records` (each env step counted from the episode's steps_taken metric
    /// when scored, else from its step records).
    pub fn from_records(records: &[EpisodeRecord], wall_s: f64) -> StepThroughput {
        let mut t = StepThroughput {
            episodes: records.len(),
            wall_s,
            env_steps: 0,
            decisions: 0,
            env_steps_per_s: 0.0,
            decisions_per_s: 0.0,
            reasoning_calls: 0,
            action_step_ms: 0.0,
            reasoning_step_ms: 0.0,
            action_tokens_per_call: 0.0,
            reasoning_tokens_per_call: 0.0,
            slot_occupancy: None,
        };
        let (mut a_ms, mut a_n, mut r_ms, mut r_n, mut a_tok, mut r_tok) =
            (0f64, 0u64, 0f64, 0u64, 0u64, 0u64);
        for r in records {
            t.env_steps += r
                .metrics
                .map(|m| m.steps_taken as u64)
                .unwrap_or(r.steps.len() as u64);
            // Steps that only drained queued primitives made no model call.
            for s in r
                .steps
                .iter()
                .filter(|s| s.action_text.is_some() || s.entropy.is_some())
            {
                t.decisions += 1;
                a_tok += s.action_tokens as u64;
                if s.mode.is_some() {
                    r_ms += s.model_ms;
                    r_n += 1;
                    r_tok += s.reasoning_tokens as u64;
                } else {
                    a_ms += s.model_ms;
                    a_n += 1;
                }
            }
        }
        let div = |a: f64, b: f64| if b > 0.0 { a / b } else { 0.0 };
        t.reasoning_calls = r_n;
        t.env_steps_per_s = div(t.env_steps as f64, wall_s);
        t.decisions_per_s = div(t.decisions as f64, wall_s);
        t.action_step_ms = div(a_ms, a_n as f64);
        t.reasoning_step_ms = div(r_ms, r_n as f64);
        t.action_tokens_per_call = div(a_tok as f64, t.decisions as f64);
        t.reasoning_tokens_per_call = div(r_tok as f64, r_n as f64);
        t
    }

    /// Human-readable lines.
    pub fn table(&self) -> String {
        let occupancy = self
            .slot_occupancy
            .map(|o| format!(" | slots {:.0} % busy", 100.0 * o))
            .unwrap_or_default();
        format!(
            "throughput: {} episodes in {:.2} s | {:.0} env steps/s | {:.1} decisions/s{}\n\
             model time per decision: {:.2} ms without reasoning, {:.2} ms with reasoning ({} reasoning calls) | tokens per call: action {:.1}, reasoning {:.1}\n",
            self.episodes,
            self.wall_s,
            self.env_steps_per_s,
            self.decisions_per_s,
            occupancy,
            self.action_step_ms,
            self.reasoning_step_ms,
            self.reasoning_calls,
            self.action_tokens_per_call,
            self.reasoning_tokens_per_call
        )
    }
}

/// Throughput of a run (written to throughput.json).
#[derive(Debug, Clone, Serialize)]
pub struct Throughput {
    /// Episodes run now.
    pub episodes: usize,
    /// Wall time, seconds.
    pub wall_s: f64,
    /// Successful requests per second.
    pub requests_per_s: f64,
    /// Completion tokens per second.
    pub completion_tokens_per_s: f64,
    /// Prompt tokens per second.
    pub prompt_tokens_per_s: f64,
    /// The raw counters.
    pub stats: ClientStats,
}

impl Throughput {
    /// Rates from counters over `wall_s`.
    pub fn new(episodes: usize, wall_s: f64, stats: ClientStats) -> Throughput {
        let per = |x: u64| if wall_s > 0.0 { x as f64 / wall_s } else { 0.0 };
        Throughput {
            episodes,
            wall_s,
            requests_per_s: per(stats.requests),
            completion_tokens_per_s: per(stats.completion_tokens),
            prompt_tokens_per_s: per(stats.prompt_tokens),
            stats,
        }
    }

    /// Human-readable lines.
    pub fn table(&self) -> String {
        let s = &self.stats;
        format!(
            "throughput: {} episodes in {:.2} s | {:.2} requests/s | {:.1} completion tokens/s | {:.1} prompt tokens/s\n\
             requests {} (action {}, reasoning {}), retries {}, failures {}, parse failures {}, replies without logprobs {}, action spans not found {}\n",
            self.episodes, self.wall_s, self.requests_per_s, self.completion_tokens_per_s,
            self.prompt_tokens_per_s, s.requests, s.action_calls, s.reasoning_calls, s.retries,
            s.failures, s.parse_failures, s.missing_logprobs, s.span_misses
        )
    }
}

/// The default gt path of an episodes file: `X.json.gz` -> `X_gt.json.gz`.
pub fn default_gt_path(episodes: &Path) -> PathBuf {
    let name = episodes
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let (stem, ext) = match name.find(".json") {
        Some(i) => (&name[..i], &name[i..]),
        None => (name.as_str(), ""),
    };
    episodes.with_file_name(format!("{stem}_gt{ext}"))
}

/// Reads records.jsonl; a torn last line (no trailing newline, from a crash mid-write) is
/// dropped and the file rewritten without it; any other bad line is an error.
pub fn read_records(path: &Path) -> Result<Vec<EpisodeRecord>, EvalRunError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(file_err(path, e)),
    };
    let mut out = Vec::new();
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    for (i, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str::<EpisodeRecord>(line) {
            Ok(r) => out.push(r),
            Err(_) if i + 1 == lines.len() && !line.ends_with('\n') => {
                let keep: String = lines[..i].concat();
                adanav_sim::write_atomic(path, keep.as_bytes()).map_err(|e| file_err(path, e))?;
            }
            Err(e) => {
                return Err(file_err(
                    path,
                    format!(
                        "line {}: not an episode record ({e}); move the file away or fix the line",
                        i + 1
                    ),
                ))
            }
        }
    }
    Ok(out)
}

fn append_record(path: &Path, r: &EpisodeRecord) -> Result<(), EvalRunError> {
    let mut line = serde_json::to_string(r).map_err(|e| file_err(path, e))?;
    line.push('\n');
    let write_err = |source| EvalRunError::Write {
        path: path.to_path_buf(),
        source,
    };
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(write_err)?;
    let before = f.metadata().map_err(write_err)?.len();
    // One write per record, then sync: a finished episode survives a crash.
    let written = f.write_all(line.as_bytes()).and_then(|()| f.sync_data());
    if let Err(e) = written {
        // A partial line (the disk filled mid-write) would be a corrupt last record: cut it
        // off, so a resume once space is freed continues from whole records.
        let _ = f.set_len(before);
        return Err(write_err(e));
    }
    Ok(())
}

/// The trajectories of episode records (entry 0 the start, then one per env step), as the
/// VLN-CE scorer reads them.
pub fn record_trajectories(records: &[EpisodeRecord]) -> Trajectories {
    records
        .iter()
        .map(|r| {
            let mut t = vec![TrajectoryEntry::new(
                r.start_position,
                r.start_heading,
                false,
            )];
            t.extend(
                r.steps
                    .iter()
                    .map(|s| TrajectoryEntry::new(s.position, s.heading, s.stop)),
            );
            (r.episode_id.clone(), t)
        })
        .collect()
}

/// What the agent of a run is made of, as `adanav eval` and `adanav serve` take it from
/// their flags: the trigger, the modes, the simulator settings the loop caps itself with,
/// the parse fallback and the root seed.
#[derive(Debug, Clone)]
pub struct AgentSpec {
    /// Heuristic trigger (ignored when `policy` is given).
    pub reasoning: Reasoning,
    /// Enabled modes.
    pub modes: ModeSetKind,
    /// A lambda-based trigger.
    pub policy: Option<LearnedPolicy>,
    /// Simulator settings (step budget, success radius).
    pub sim: SimEnvConfig,
    /// Primitive taken on a parse failure.
    pub parse_fallback: Action,
    /// Root seed.
    pub seed: u64,
}

impl AgentSpec {
    /// The agent of `reasoning` (or, when given, the lambda-based `policy`) over `modes`,
    /// on the default simulator settings, stopping on an unparsable action text (the
    /// parser's default fallback), root seed 0; set the other fields by struct update.
    pub fn new(reasoning: Reasoning, modes: ModeSetKind, policy: Option<LearnedPolicy>) -> Self {
        AgentSpec {
            reasoning,
            modes,
            policy,
            sim: SimEnvConfig::default(),
            parse_fallback: adanav_model::parse::ParserConfig::default()
                .fallback
                .action(),
            seed: 0,
        }
    }
}

/// The trigger of a heuristic `reasoning` or, when given, a lambda-based `policy`, with
/// the policy's UAR block and prior: how every evaluation (the CLI's, the server's, the
/// Python step-by-step trigger) builds it.
pub fn build_trigger(
    reasoning: Reasoning,
    policy: Option<&LearnedPolicy>,
) -> Result<(Trigger, Option<UarBlock>, PriorConfig), EvalRunError> {
    let heuristic = |kind, interval| TriggerConfig {
        kind,
        interval,
        ..TriggerConfig::default()
    };
    let (cfg, lambda, uar, prior) = match policy {
        Some(p) => {
            let t = Trigger::from_config(&heuristic(p.kind, 1), p.lambda)?;
            return Ok((t.with_threshold(p.threshold), p.uar.clone(), p.prior));
        }
        None => {
            let cfg = match reasoning {
                Reasoning::None => heuristic(TriggerKind::None, 1),
                Reasoning::Always => heuristic(TriggerKind::Always, 1),
                Reasoning::Every(n) => heuristic(TriggerKind::Interval, n),
                Reasoning::Random(rate) => TriggerConfig {
                    kind: TriggerKind::Random,
                    random_rate: rate,
                    ..TriggerConfig::default()
                },
            };
            (cfg, 1.0, None, PriorConfig::default())
        }
    };
    Ok((Trigger::from_config(&cfg, lambda)?, uar, prior))
}

impl AgentSpec {
    /// The agent of this spec: builds its trigger and checks a UAR block against the
    /// model's feature sizes `dims` and the modes. One construction for evaluation, serving
    /// and the budget search.
    pub fn build(&self, dims: adanav::FeatureDims) -> Result<Agent, EvalRunError> {
        let spec = self;
        let modes = ModeSet::from_kind(&spec.modes)?;
        let (trigger, uar, prior) = build_trigger(spec.reasoning, spec.policy.as_ref())?;
        if trigger.needs_uar() && uar.is_none() {
            return Err(adanav::CoreError::config(
                "policy.uar",
                "this trigger needs a trained UAR block (adanav train)",
            )
            .into());
        }
        if let Some(u) = &uar {
            let (have, d) = (dims, u.dims());
            if (d.obs, d.instr, d.outputs) != (have.obs, have.instr, modes.num_outputs()) {
                return Err(adanav::CoreError::config(
                    "policy.uar",
                    format!(
                        "the UAR block was trained for obs {} / instr {} features and {} outputs, \
                         but this model gives {} / {} and the modes give {} outputs: evaluate \
                         with the model and --modes it was trained with",
                        d.obs,
                        d.instr,
                        d.outputs,
                        have.obs,
                        have.instr,
                        modes.num_outputs()
                    ),
                )
                .into());
            }
        }
        Ok(Agent {
            modes,
            uar,
            trigger,
            prior,
            cfg: AgentConfig {
                max_steps: spec.sim.agent.max_steps as u32,
                parse_fallback: spec.parse_fallback,
                history: spec
                    .policy
                    .as_ref()
                    .map_or_else(adanav::HistoryConfig::default, |p| p.history),
                ..AgentConfig::default()
            },
            success_distance: spec.sim.agent.success_distance,
            seed: spec.seed,
            scripts: None,
        })
    }
}

/// Runs the evaluation with `model` on the simulator ([`SimEnvSource`]); `progress` gets
/// an [`EvalProgress::Episodes`] every `batch` finished episodes.
pub fn run_eval<M: NavModel<Obs = RgbFrame>>(
    model: &mut M,
    opts: &EvalOptions,
    progress: impl FnMut(&EvalProgress),
) -> Result<EvalSummary, EvalRunError> {
    run_eval_in(model, opts, progress, SimEnvSource::new)
}

/// [`run_eval`] on envs of another observation type: `make_source` builds them over the
/// episodes still to run (the oracle-reasoning diagnostic's privileged envs,
/// [`crate::oracle_reasoning::OracleEnvSource`]).
pub fn run_eval_in<M, S>(
    model: &mut M,
    opts: &EvalOptions,
    mut progress: impl FnMut(&EvalProgress),
    make_source: impl FnOnce(Vec<adanav_sim::Episode>, SimEnvConfig) -> adanav::Result<S>,
) -> Result<EvalSummary, EvalRunError>
where
    M: NavModel,
    S: EnvSource,
    S::Env: NavEnv<Obs = M::Obs>,
{
    if opts.batch == 0 {
        return Err(adanav::CoreError::config("batch", "must be at least 1").into());
    }
    let file =
        adanav_sim::read_episodes(&opts.episodes).map_err(|e| file_err(&opts.episodes, e))?;
    let mut selected = file.episodes.clone();
    if let Some(n) = opts.limit {
        selected.truncate(n);
    }
    std::fs::create_dir_all(&opts.out).map_err(|e| file_err(&opts.out, e))?;
    let records_path = opts.out.join("records.jsonl");
    let existing = read_records(&records_path)?;
    if !opts.resume && !existing.is_empty() {
        return Err(file_err(
            &records_path,
            format!("already holds {} records; pass --resume to continue that run, or choose another --out", existing.len()),
        ));
    }
    check_run_identity(&opts.out, opts, !existing.is_empty(), &mut progress)?;
    let done: HashSet<String> = existing.iter().map(|r| r.episode_id.clone()).collect();
    let todo: Vec<_> = selected
        .iter()
        .filter(|e| !done.contains(&e.episode_id.0))
        .cloned()
        .collect();
    let skipped = selected.len() - todo.len();
    let source = make_source(todo, opts.agent.sim)?;
    let agent = opts.agent.build(model.feature_dims())?;
    let t0 = Instant::now();
    let mut ran = 0;
    // Continuous batching: a slot whose episode ends starts the next one at once. Each
    // episode's record is appended (and synced) the moment it ends, so a crash or a server
    // that stays down loses only the episodes still running.
    let mut write_err = None;
    let envs = (0..source.len()).map(|i| source.make(i).map(|e| (e, 0u64)));
    let streamed = agent.run_stream(model, envs, opts.batch, |_, r| {
        append_record(&records_path, &r.record).map_err(|e| {
            let msg = e.to_string();
            write_err = Some(e);
            // Stops the loop; the caller gets `write_err` itself.
            adanav::CoreError::Env {
                episode_id: r.record.episode_id.clone(),
                problem: msg,
            }
        })?;
        ran += 1;
        if ran % opts.batch == 0 || ran == source.len() {
            progress(&EvalProgress::Episodes {
                done: ran + skipped,
                total: selected.len(),
                skipped,
                wall_s: t0.elapsed().as_secs_f64(),
            });
        }
        Ok(())
    });
    if let Some(e) = write_err {
        return Err(e);
    }
    let stream = streamed?;
    let wall_s = t0.elapsed().as_secs_f64();

    let all = read_records(&records_path)?;
    let wanted: HashSet<&str> = selected.iter().map(|e| e.episode_id.0.as_str()).collect();
    let records: Vec<EpisodeRecord> = all
        .into_iter()
        .filter(|r| wanted.contains(r.episode_id.as_str()))
        .collect();
    let parse_failures = records.iter().map(|r| r.parse_failures as u64).sum();
    let gt_path = opts
        .gt
        .clone()
        .unwrap_or_else(|| default_gt_path(&opts.episodes));
    let report = if gt_path.exists() {
        let gt = adanav_sim::read_gt(&gt_path).map_err(|e| file_err(&gt_path, e))?;
        let sub = EpisodeFile {
            episodes: selected,
            ..file
        };
        let report = adanav_eval::score(
            &sub,
            &gt,
            &record_trajectories(&records),
            &ScoreConfig::default(),
        )?;
        let json = report.metrics_json()?;
        let path = opts.out.join("metrics.json");
        adanav_sim::write_atomic(&path, json.as_bytes()).map_err(|e| file_err(&path, e))?;
        Some(report)
    } else if opts.gt.is_some() {
        return Err(file_err(&gt_path, "gt file not found"));
    } else {
        progress(&EvalProgress::Note(format!(
            "no gt file at {} (pass --gt): records written, not scored",
            gt_path.display()
        )));
        None
    };
    Ok(EvalSummary {
        ran,
        skipped,
        wall_s,
        report,
        parse_failures,
        slot_occupancy: stream.occupancy(),
    })
}

/// Writes `DIR/throughput.json` atomically.
pub fn write_throughput(dir: &Path, t: &Throughput) -> Result<(), EvalRunError> {
    let path = dir.join("throughput.json");
    let json = serde_json::to_string_pretty(t).map_err(|e| file_err(&path, e))?;
    adanav_sim::write_atomic(&path, json.as_bytes()).map_err(|e| file_err(&path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reasoning_flags_and_gt_paths() {
        assert_eq!("none".parse::<Reasoning>(), Ok(Reasoning::None));
        assert_eq!("every-3".parse::<Reasoning>(), Ok(Reasoning::Every(3)));
        assert!("every-0".parse::<Reasoning>().is_err());
        assert!("sometimes".parse::<Reasoning>().is_err());
        assert_eq!(
            default_gt_path(Path::new("/d/val_unseen.json.gz")),
            PathBuf::from("/d/val_unseen_gt.json.gz")
        );
    }

    #[test]
    fn torn_last_line_is_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("records.jsonl");
        let r = EpisodeRecord {
            episode_id: "1".into(),
            ..EpisodeRecord::default()
        };
        append_record(&p, &r).unwrap();
        let mut text = std::fs::read_to_string(&p).unwrap();
        text.push_str("{\"episode_id\": \"2\", \"ste");
        std::fs::write(&p, &text).unwrap();
        let got = read_records(&p).unwrap();
        assert_eq!(got.len(), 1);
        assert!(std::fs::read_to_string(&p).unwrap().ends_with("}\n"));
        std::fs::write(&p, "garbage\n{}\n").unwrap();
        assert!(read_records(&p).unwrap_err().to_string().contains("line 1"));
    }
}
