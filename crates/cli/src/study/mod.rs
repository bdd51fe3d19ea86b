//! The AdaNav study behind `adanav demo` and `adanav ablate`, stage by stage, each stage
//! resumable from what it left on disk:
//!
//! 1. dataset: the default dataset in `data` (generated when missing);
//! 2. calibration: the base model without reasoning on validation (val_seen) episodes, then
//!    tau0 = the configured percentile of per-episode maxima of H_score, the running mean of
//!    action entropy the prior reads (AdaNav Sec. 3.3; `adanav::calibrate` says why not the
//!    step entropy);
//! 3. training: Heuristic-to-RL of the UAR block on train episodes, G rollouts each
//!    (`adanav::train`, Algorithm 1);
//! 4. evaluation of the variants on val_unseen (one directory per variant with
//!    `records.jsonl` + `metrics.json`; a variant with all its records is not rerun);
//! 5. report: `results.md` / `results.json`, plots and the episode GIF (adanav-report).
//!
//! Layout of the study directory: `study.json` (the resolved config; a resumed study must
//! use the same), `calibration/`, `train/<arm>/`, `eval/<variant>/`, the report files.

pub mod frontier;
pub mod main_table;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use serde::{Deserialize, Serialize};

use adanav::calibrate::CALIBRATION_FILE;
use adanav::checkpoint::load_meta;
use adanav::{
    calibrate_tau0, train, Calibration, CalibrationStatistic, ModeSetKind, PriorConfig,
    TrainConfig, TrainOptions, TriggerKind,
};
use adanav_eval::EpisodeRecord;
use adanav_model::SimEnvSource;
use adanav_run::budget::{calibrate_threshold, BudgetPoint};
use adanav_run::oracle_reasoning::{
    OracleEnvSource, OracleReasoner, ReasoningText, REASONING_TEXT_FILE,
};
use adanav_run::{
    read_records, run_eval_in, AgentSpec, EvalOptions, EvalProgress, LearnedPolicy, Reasoning,
};
use adanav_vla::{EmbeddedModel, GenerationConfig};

/// The held-out learning curve of a training arm, one JSON line per point.
pub const HELDOUT_FILE: &str = "heldout.jsonl";

/// The arms whose held-out curves are drawn: AdaNav's and w/o HP's.
pub const HELDOUT_ARMS: [&str; 2] = ["main", "rl_only"];

/// One point of the held-out learning curve: the block after `iteration` iterations on
/// val_seen episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeldoutPoint {
    /// Iterations trained.
    pub iteration: usize,
    /// lambda of the evaluation (the schedule's after `iteration`; 0 for the learned
    /// policy alone).
    pub lambda: f64,
    /// Episodes evaluated.
    pub episodes: usize,
    /// Success rate and its 95 % Wilson interval, fractions.
    pub sr: f64,
    pub sr_lo: f64,
    pub sr_hi: f64,
    /// Mean SPL.
    pub spl: f64,
    /// Reasoning calls per episode.
    pub calls_per_episode: f64,
}

impl HeldoutPoint {
    /// The point of scored `records`.
    pub fn of(iteration: usize, lambda: f64, records: &[EpisodeRecord]) -> HeldoutPoint {
        let n = records.len();
        let metrics: Vec<_> = records.iter().filter_map(|r| r.metrics).collect();
        let successes = metrics.iter().filter(|m| m.success > 0.5).count();
        let ci = adanav_eval::stats::wilson(successes as u64, n as u64, 1.96);
        let calls: usize = records
            .iter()
            .map(|r| r.steps.iter().filter(|s| s.mode.is_some()).count())
            .sum();
        let per = |x: f64| if n == 0 { 0.0 } else { x / n as f64 };
        HeldoutPoint {
            iteration,
            lambda,
            episodes: n,
            sr: per(successes as f64),
            sr_lo: ci.lo,
            sr_hi: ci.hi,
            spl: per(metrics.iter().map(|m| m.spl).sum()),
            calls_per_episode: per(calls as f64),
        }
    }
}

/// The points of a held-out curve file (none when it does not exist).
pub fn read_heldout(path: &Path) -> anyhow::Result<Vec<HeldoutPoint>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .enumerate()
        .map(|(i, l)| {
            serde_json::from_str(l)
                .with_context(|| format!("{} line {}: not a held-out point", path.display(), i + 1))
        })
        .collect()
}

/// Settings of a study (`configs/demo.toml`, `configs/study.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StudyConfig {
    /// Root seed of training and evaluation (default 0).
    pub seed: u64,
    /// Dataset directory (`adanav generate --out`; generated with the defaults when
    /// missing; default `data/default`).
    pub data: PathBuf,
    /// Embedded-model checkpoint (default `models/vla-phase10`, the default pairing's).
    pub checkpoint: PathBuf,
    /// Decode reasoning clauses as instruction spans (default true, the default pairing's;
    /// `adanav_vla::span`).
    pub instruction_spans: bool,
    /// val_seen episodes run without reasoning to calibrate tau0 (default 40).
    pub calibration_episodes: usize,
    /// Percentile of per-episode maxima that sets tau0 (default 85).
    pub calibration_percentile: f64,
    /// The per-step value whose per-episode maxima are calibrated (default `h_score`, the
    /// prior's input; `step_entropy` is the paper's wording).
    pub calibration_statistic: CalibrationStatistic,
    /// Train episodes the UAR block trains on (default 12): the first N of the mix below.
    pub train_episodes: usize,
    /// Share of RxR-style episodes among them, in [0, 1]: the paper trains on R2R and RxR
    /// together (default 0: R2R-style only). The two styles are interleaved in a fixed
    /// order (`mixed_train_episodes`), so every prefix holds about this share.
    pub train_rxr_share: f64,
    /// First N val_unseen episodes evaluated (default 50).
    pub eval_episodes: usize,
    /// Interval of the fixed-interval baseline, decision steps (default 5).
    pub interval: u32,
    /// Episodes in flight during evaluation (default 16).
    pub batch: usize,
    /// Heuristic-to-RL settings (the prior's tau0 is replaced by the calibrated value).
    pub train: TrainConfig,
    /// Every this many training iterations, the block of the main and the w/o HP arm as it
    /// stands (AdaNav's trigger at the iteration's lambda) is evaluated on the first
    /// `heldout_episodes` val_seen episodes: the held-out learning curve,
    /// `train/<arm>/heldout.jsonl` and a plot in the report (default 0: none).
    pub heldout_every: usize,
    /// val_seen episodes of each held-out evaluation (default 100; never val_unseen, the
    /// test split).
    pub heldout_episodes: usize,
    /// Most GIF frames (default 120).
    pub gif_max_frames: usize,
    /// Env step cap per episode (default 500, VLN-CE's).
    pub max_steps: usize,
    /// A committed UAR run directory (holding `main/` and `rl_only/` training runs and
    /// `provenance.json`) evaluated instead of training the two arms (default
    /// `models/uar-phase10`, the full-size study's). `adanav demo --retrain` trains fresh
    /// ones at this config's size; `uar = "train"` in a config trains them.
    #[serde(with = "uar_source")]
    pub uar: Option<PathBuf>,
    /// Whose reasoning texts every run of the study reasons with, in training and in
    /// evaluation: `model` (its own, the default), `oracle` or `oracle:Q` (the oracle's,
    /// each call's replaced by the model's own with probability Q). The oracle's texts are
    /// privileged ground truth: a reasoner of known value to test a trigger with, never a
    /// result of the model; the report says so in its title.
    pub reasoning_text: ReasoningText,
    /// What `adanav ablate` sweeps.
    pub ablate: AblateConfig,
}

/// `uar` in files: a directory, or `"train"` for none (TOML has no null).
mod uar_source {
    use std::path::PathBuf;

    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &Option<PathBuf>, s: S) -> Result<S::Ok, S::Error> {
        match v {
            Some(p) => s.serialize_str(&p.to_string_lossy()),
            None => s.serialize_str(TRAIN),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<PathBuf>, D::Error> {
        let text = String::deserialize(d)?;
        Ok((text != TRAIN).then(|| PathBuf::from(text)))
    }

    const TRAIN: &str = "train";
}

/// The sweeps of `adanav ablate`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AblateConfig {
    /// tau0 percentiles (Table 5b; default [80, 85, 90]).
    pub percentiles: Vec<f64>,
    /// Mode spacings delta, in the prior's units (Table 5b; default [0.5, 1, 2] spreads;
    /// the paper sweeps 0.1, 0.2, 0.3 nats).
    pub deltas: Vec<f64>,
    /// Bump widths sigma, in the prior's units (Table 5c; default [0.25 .. 2] spreads; the
    /// paper sweeps 0.05 .. 0.30 nats).
    pub sigmas: Vec<f64>,
    /// Single-mode and generic-prompt variants (Table 8; default true).
    pub modes: bool,
    /// RxR-style val_unseen episodes of the zero-shot cross-dataset run (Table 2; default
    /// the same as `eval_episodes` when 0).
    pub cross_dataset_episodes: usize,
    /// The data-scale study: fractions of `train_episodes` (and of `iterations`, so each
    /// arm visits its episodes as often as the main arm) that smaller arms train on, as the
    /// paper's 1K / 2K / 3K rows (default [1/3, 2/3]; the main arm is the full set).
    pub data_scales: Vec<f64>,
    /// Compare the prior in nats (the paper's delta 0.2, sigma 0.15) with the main arm's
    /// units (default true).
    pub prior_units: bool,
    /// The SR-versus-calls frontier.
    pub frontier: FrontierConfig,
}

/// The operating points of the frontier table: fixed intervals, AdaNav (the main arm's
/// block) at calls budgets and at its argmax, random triggers at AdaNav's rates, the prior
/// and always, every one on the same val_unseen episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrontierConfig {
    /// N of the interval-N rows, decision steps (default [2, 5, 10, 20, 40]).
    pub intervals: Vec<u32>,
    /// Calls per episode of AdaNav's budget rows (default [1, 2, 3, 5]); each threshold is
    /// chosen on val_seen (`adanav_run::budget`), never on the test split.
    pub budgets: Vec<f64>,
    /// val_seen episodes each budget's threshold is chosen on (default 150).
    pub budget_episodes: usize,
}

impl Default for FrontierConfig {
    fn default() -> Self {
        FrontierConfig {
            intervals: vec![2, 5, 10, 20, 40],
            budgets: vec![1.0, 2.0, 3.0, 5.0],
            budget_episodes: 150,
        }
    }
}

impl FrontierConfig {
    /// Whether there is anything to run (both lists empty: no frontier table).
    pub fn enabled(&self) -> bool {
        !(self.intervals.is_empty() && self.budgets.is_empty())
    }
}

impl Default for AblateConfig {
    fn default() -> Self {
        AblateConfig {
            percentiles: vec![80.0, 85.0, 90.0],
            // In calibrated spreads, the default prior's units (half, once and twice the
            // main delta of 1; sigma around its 0.75), as the paper sweeps around 0.2 / 0.15.
            deltas: vec![0.5, 1.0, 2.0],
            sigmas: vec![0.25, 0.5, 0.75, 1.0, 1.5, 2.0],
            modes: true,
            cross_dataset_episodes: 0,
            data_scales: vec![1.0 / 3.0, 2.0 / 3.0],
            prior_units: true,
            frontier: FrontierConfig::default(),
        }
    }
}

impl Default for StudyConfig {
    fn default() -> Self {
        StudyConfig {
            seed: 0,
            data: PathBuf::from("data/default"),
            checkpoint: PathBuf::from(crate::pairing::DEFAULT_CHECKPOINT),
            instruction_spans: true,
            calibration_episodes: 40,
            calibration_percentile: 85.0,
            calibration_statistic: CalibrationStatistic::default(),
            train_episodes: 12,
            train_rxr_share: 0.0,
            eval_episodes: 50,
            interval: 5,
            batch: 16,
            heldout_every: 0,
            heldout_episodes: 100,
            train: TrainConfig {
                iterations: 6,
                episodes_per_iteration: 2,
                group_size: 4,
                checkpoint_every: 1,
                modes: crate::pairing::Pairing::Default.modes(),
                prior: PriorConfig::in_spreads(),
                ..TrainConfig::default()
            },
            gif_max_frames: 120,
            max_steps: 500,
            uar: Some(PathBuf::from(COMMITTED_UAR)),
            reasoning_text: ReasoningText::Model,
            ablate: AblateConfig::default(),
        }
    }
}

/// Overrides of the study config shared by `demo` and `ablate`.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct StudyOverrides {
    /// `vla-base`: the earlier pairing (models/vla-base, all three modes, free decoding)
    /// instead of the config's checkpoint, modes and decoding; implies --retrain.
    #[arg(long, value_enum)]
    pub pairing: Option<crate::pairing::Pairing>,
    /// `nats`: the prior's delta 0.2 and sigma 0.15 in nats, as the paper states them,
    /// instead of the config's (by default 1 and 0.75 calibrated spreads); implies --retrain.
    #[arg(long, value_enum)]
    pub prior_units: Option<crate::flags::PriorUnitsArg>,
    /// Train the UAR blocks instead of evaluating the committed ones (at the config's size).
    #[arg(long)]
    pub retrain: bool,
    /// Whose reasoning texts the study reasons with: `model` (its own), `oracle` (privileged
    /// ground truth, a reasoner of known value; the report says so) or `oracle:Q` (each
    /// call's text the model's own with probability Q). Overrides the config's
    /// `reasoning_text`.
    #[arg(long, value_parser = crate::flags::parse_reasoning_text)]
    pub reasoning_text: Option<ReasoningText>,
}

impl StudyOverrides {
    /// Applies the flags to `cfg`.
    pub fn apply(&self, cfg: &mut StudyConfig) {
        if let Some(p) = self.pairing {
            cfg.checkpoint = PathBuf::from(p.checkpoint());
            cfg.train.modes = p.modes();
            cfg.instruction_spans = p.instruction_spans();
            if p != crate::pairing::Pairing::Default {
                cfg.uar = None;
            }
        }
        if let Some(u) = self.prior_units {
            let tau0 = cfg.train.prior.tau0;
            // The sweeps of `ablate` follow the units (the paper's values in nats).
            (cfg.train.prior, cfg.ablate.deltas, cfg.ablate.sigmas) = match u {
                crate::flags::PriorUnitsArg::Spread => (
                    PriorConfig::in_spreads(),
                    AblateConfig::default().deltas,
                    AblateConfig::default().sigmas,
                ),
                crate::flags::PriorUnitsArg::Nats => (
                    PriorConfig::default(),
                    vec![0.1, 0.2, 0.3],
                    vec![0.05, 0.10, 0.15, 0.20, 0.25, 0.30],
                ),
            };
            cfg.train.prior.tau0 = tau0;
            cfg.uar = None;
        }
        if self.retrain {
            cfg.uar = None;
        }
        if let Some(t) = self.reasoning_text {
            cfg.reasoning_text = t;
        }
    }
}

/// Reads a study config (defaults when `None`).
pub fn read_config(path: Option<&Path>) -> anyhow::Result<StudyConfig> {
    Ok(match path {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            parse_config(&text).with_context(|| format!("parsing {}", p.display()))?
        }
        None => StudyConfig::default(),
    })
}

/// The struct-valued fields of `TrainConfig`: a study config's table for one of them is laid
/// over the study default's field by field.
const TRAIN_SECTIONS: &[&str] = &["prior", "schedule", "reward", "agent", "uar", "history"];

/// Parses a study config. A `[train]` table is laid over the study's own training defaults
/// (its modes, prior units, sizes), not over `TrainConfig`'s (the paper's): with plain
/// serde defaults, a config that set one training key silently got the paper's prior in
/// nats and all three modes. Keys replace the default's value, except that the tables of
/// [`TRAIN_SECTIONS`] are merged key by key.
pub fn parse_config(text: &str) -> anyhow::Result<StudyConfig> {
    let mut user: toml::Table = toml::from_str(text)?;
    if let Some(train) = user.remove("train") {
        let toml::Value::Table(train) = train else {
            anyhow::bail!("`train` must be a table ([train])");
        };
        let mut base = toml::Table::try_from(&StudyConfig::default().train)
            .context("serialising the study's training defaults")?;
        for (k, v) in train {
            match (base.get_mut(&k), v) {
                (Some(toml::Value::Table(b)), toml::Value::Table(u))
                    if TRAIN_SECTIONS.contains(&k.as_str()) =>
                {
                    b.extend(u);
                }
                (_, v) => {
                    base.insert(k, v);
                }
            }
        }
        user.insert("train".into(), toml::Value::Table(base));
    }
    Ok(user.try_into()?)
}

pub use crate::default_model::{COMMITTED_UAR, PROVENANCE_FILE};

/// Runs `$body` with `$model` bound to the study's model as the reasoner its config names
/// (the model itself, or the model with the oracle's texts) and `$source` to the matching
/// env-source constructor (`fn(Vec<Episode>, SimEnvConfig) -> Result<_>`): the one place
/// where `reasoning_text` chooses the types a stage runs with.
macro_rules! with_reasoner {
    ($study:expr, |$model:ident, $source:ident| $body:expr) => {
        match $study.cfg.reasoning_text {
            ReasoningText::Model => {
                let $model = &mut $study.model;
                let $source = SimEnvSource::new;
                $body
            }
            ReasoningText::Oracle { corrupt } => {
                let mut oracle = OracleReasoner::with_corruption(&mut $study.model, corrupt);
                let $model = &mut oracle;
                let $source = OracleEnvSource::new;
                $body
            }
        }
    };
}

/// The training episodes' envs, of the type the study's reasoning text needs.
enum TrainEnvs {
    Model(SimEnvSource),
    /// With the probability that a call's text is the model's own.
    Oracle(OracleEnvSource, f64),
}

/// A running study: its directory, config, model and progress display.
pub struct Study {
    /// Study directory.
    pub dir: PathBuf,
    /// Resolved config.
    pub cfg: StudyConfig,
    /// The base model (shared by every stage; `begin` resets it per batch).
    pub model: EmbeddedModel,
    /// Wall time per stage, seconds (reported).
    pub timings: Vec<(String, f64)>,
    started: Instant,
    /// Held while the study runs: no second process writes the directory.
    _lock: crate::lock::DirLock,
}

/// The file of `split` in the dataset (`r2r` or `rxr` style).
pub fn split_file(data: &Path, style: &str, split: &str) -> PathBuf {
    let stem = if style == "rxr" {
        format!("{split}_guide")
    } else {
        split.to_string()
    };
    data.join(style).join(split).join(format!("{stem}.json.gz"))
}

/// The first `n` training episodes of a mix of the R2R-style and RxR-style train splits
/// with `rxr_share` of RxR-style ones: episode `i` (0-based) of the mix is RxR-style when
/// `floor((i + 1) share) > floor(i share)`, so each prefix holds `floor(len share)` of
/// them, spread evenly; within a style the split's order is kept, and RxR-style ids get
/// the prefix `rxr-`. Short splits are an error naming the file.
pub fn mixed_train_episodes(
    data: &Path,
    n: usize,
    rxr_share: f64,
) -> anyhow::Result<Vec<adanav_sim::episode::Episode>> {
    if !(0.0..=1.0).contains(&rxr_share) {
        bail!("train_rxr_share = {rxr_share}: must be in [0, 1]");
    }
    let n_rxr = (n as f64 * rxr_share).floor() as usize;
    let read = |style: &str, want: usize| -> anyhow::Result<Vec<adanav_sim::episode::Episode>> {
        if want == 0 {
            return Ok(Vec::new());
        }
        let path = split_file(data, style, "train");
        let file = adanav_sim::read_episodes(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        if file.episodes.len() < want {
            bail!(
                "{} holds {} episodes, the study asks for {want} (train_episodes x its share): \
                 generate a larger dataset or lower train_episodes",
                path.display(),
                file.episodes.len()
            );
        }
        Ok(file.episodes.into_iter().take(want).collect())
    };
    let mut r2r = read("r2r", n - n_rxr)?.into_iter();
    // The two splits number their episodes alike; rollout seeds derive from the id, so the
    // RxR-style ones are renamed `rxr-<id>` in the mix.
    let mut rxr = read("rxr", n_rxr)?.into_iter().map(|mut e| {
        e.episode_id = adanav_sim::Id(format!("rxr-{}", e.episode_id));
        e
    });
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let is_rxr = ((i + 1) as f64 * rxr_share).floor() > (i as f64 * rxr_share).floor();
        let next = if is_rxr { rxr.next() } else { r2r.next() };
        // Rounding can leave one style a step short; take the other.
        match next.or_else(|| r2r.next()).or_else(|| rxr.next()) {
            Some(e) => out.push(e),
            None => break,
        }
    }
    Ok(out)
}

/// A variant's directory name: its name with `/` dropped and spaces as `_` ("w/o RL" ->
/// "wo_RL").
pub fn dir_name(name: &str) -> String {
    name.chars()
        .filter(|c| *c != '/')
        .map(|c| if c.is_whitespace() { '_' } else { c })
        .collect()
}

fn bar(len: u64, prefix: &str) -> indicatif::ProgressBar {
    let b = indicatif::ProgressBar::new(len);
    b.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix:>24} {bar:30} {pos}/{len} {msg} [{elapsed_precise} < {eta_precise}]",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    b.set_prefix(prefix.to_string());
    b
}

impl Study {
    /// Opens (or, with `resume`, reopens) the study in `dir` and loads the model.
    pub fn open(dir: &Path, cfg: StudyConfig, resume: bool) -> anyhow::Result<Study> {
        let lock = crate::lock::DirLock::acquire(dir)?;
        let cfg_path = dir.join("study.json");
        if cfg_path.exists() {
            if !resume {
                bail!(
                    "{} holds a study already: pass --resume to continue it, or choose another --out",
                    dir.display()
                );
            }
            let text = std::fs::read_to_string(&cfg_path)
                .with_context(|| format!("reading {}", cfg_path.display()))?;
            let old: StudyConfig = serde_json::from_str(&text)
                .with_context(|| format!("parsing {}", cfg_path.display()))?;
            if old != cfg {
                bail!(
                    "{} was started with another config: resume with the same config (or flags), or choose another --out",
                    cfg_path.display()
                );
            }
        }
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        adanav_sim::write_atomic(&cfg_path, serde_json::to_string_pretty(&cfg)?.as_bytes())?;
        let mut model = crate::default_model::load(&cfg.checkpoint)?;
        model.set_generation(GenerationConfig {
            instruction_spans: cfg.instruction_spans,
            ..GenerationConfig::default()
        });
        Ok(Study {
            dir: dir.to_path_buf(),
            cfg,
            model,
            timings: Vec::new(),
            started: Instant::now(),
            _lock: lock,
        })
    }

    /// The simulator settings of every stage: the model's camera, the study's step cap.
    pub fn sim_config(&self) -> adanav_model::SimEnvConfig {
        let mut sim = self.model.sim_config();
        sim.agent.max_steps = self.cfg.max_steps;
        sim
    }

    /// Seconds since the study was opened in this process.
    pub fn elapsed(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    /// Stage 1: the dataset exists (generated with the defaults when missing).
    pub fn ensure_dataset(&mut self) -> anyhow::Result<()> {
        let probe = split_file(&self.cfg.data, "r2r", "val_unseen");
        if probe.is_file() {
            return Ok(());
        }
        let t = Instant::now();
        let dcfg = adanav_sim::dataset::DatasetConfig {
            seed: self.cfg.seed,
            ..Default::default()
        };
        let b = bar(0, "dataset");
        adanav_sim::dataset::generate_dataset(&dcfg, &self.cfg.data, &|p| {
            b.set_message(format!("{p:?}"));
            b.tick();
        })
        .with_context(|| format!("generating the dataset into {}", self.cfg.data.display()))?;
        b.finish_and_clear();
        self.timings
            .push(("dataset".into(), t.elapsed().as_secs_f64()));
        Ok(())
    }

    /// Runs (or reuses) one evaluation variant into `eval/<name>`; returns its scored
    /// records (step details from records.jsonl, metrics from the scorer).
    #[allow(clippy::too_many_arguments)]
    pub fn variant(
        &mut self,
        name: &str,
        episodes: &Path,
        limit: usize,
        reasoning: Reasoning,
        policy: Option<LearnedPolicy>,
        modes: ModeSetKind,
    ) -> anyhow::Result<Vec<EpisodeRecord>> {
        let out = self.dir.join("eval").join(dir_name(name));
        let records_path = out.join("records.jsonl");
        let have = if records_path.exists() {
            read_records(&records_path)?.len()
        } else {
            0
        };
        let t = Instant::now();
        let b = bar(limit as u64, name);
        b.set_position(have as u64);
        let agent = AgentSpec {
            seed: self.cfg.seed,
            sim: self.sim_config(),
            ..AgentSpec::new(reasoning, modes, policy)
        };
        let opts = EvalOptions {
            limit: Some(limit),
            batch: self.cfg.batch,
            resume: true,
            ..EvalOptions::new(episodes.to_path_buf(), out.clone(), agent, self.model_id()?)
        };
        let progress = |p: &EvalProgress| {
            if let EvalProgress::Episodes { done, .. } = p {
                b.set_position(*done as u64);
            }
        };
        let summary = with_reasoner!(self, |model, source| run_eval_in(
            model, &opts, progress, source
        ))
        .map_err(crate::cmd::eval::eval_failed(format!(
            "evaluating `{name}`"
        )))?;
        b.finish_and_clear();
        if summary.ran > 0 {
            self.timings
                .push((format!("eval {name}"), t.elapsed().as_secs_f64()));
        }
        let report = summary
            .report
            .with_context(|| format!("{} has no gt file beside it", episodes.display()))?;
        let metrics: HashMap<String, adanav_eval::EpisodeMetrics> = report
            .records
            .iter()
            .filter_map(|r| r.metrics.map(|m| (r.episode_id.clone(), m)))
            .collect();
        let mut records = read_records(&records_path)?;
        let order: HashMap<String, usize> = report
            .records
            .iter()
            .enumerate()
            .map(|(i, r)| (r.episode_id.clone(), i))
            .collect();
        records.retain(|r| order.contains_key(&r.episode_id));
        records.sort_by_key(|r| order[&r.episode_id]);
        for r in &mut records {
            r.metrics = metrics.get(&r.episode_id).copied();
        }
        Ok(records)
    }

    /// The identity of the runs' model: the weights' digest, marked with the reasoning text
    /// when it is the oracle's (its records never pass for the model's).
    pub fn model_id(&self) -> anyhow::Result<serde_json::Value> {
        let id = self
            .model
            .identity()
            .context("digesting the model's weights")?;
        Ok(self.cfg.reasoning_text.mark_model_id(id))
    }

    /// The threshold at which `policy` reasons `budget` times per episode on the first
    /// `episodes` val_seen episodes (never the test split), kept as `eval/<name>/budget.json`
    /// and reused from there when the study resumes.
    pub fn budget_point(
        &mut self,
        name: &str,
        policy: &LearnedPolicy,
        modes: ModeSetKind,
        budget: f64,
        episodes: usize,
    ) -> anyhow::Result<BudgetPoint> {
        let dir = self.dir.join("eval").join(dir_name(name));
        let file = dir.join(crate::flags::BUDGET_FILE);
        if file.is_file() {
            let text = std::fs::read_to_string(&file)
                .with_context(|| format!("reading {}", file.display()))?;
            let p: BudgetPoint = serde_json::from_str(&text).with_context(|| {
                format!("parsing {} (delete it to search again)", file.display())
            })?;
            if p.budget == budget && p.episodes == episodes {
                return Ok(p);
            }
            bail!(
                "{} holds the threshold of budget {} on {} episodes, not {budget} on {episodes}: \
                 delete it, or resume with the config it was made with",
                file.display(),
                p.budget,
                p.episodes
            );
        }
        let path = split_file(&self.cfg.data, "r2r", "val_seen");
        let mut eps = adanav_sim::read_episodes(&path)
            .with_context(|| format!("reading {}", path.display()))?
            .episodes;
        eps.truncate(episodes);
        let spec = AgentSpec {
            sim: self.sim_config(),
            seed: self.cfg.seed,
            ..AgentSpec::new(Reasoning::None, modes, Some(policy.clone()))
        };
        let (sim, batch) = (self.sim_config(), self.cfg.batch);
        let t = Instant::now();
        let b = bar(
            adanav_run::budget::PROBES as u64,
            &format!("{name} threshold"),
        );
        let point = with_reasoner!(self, |model, source| calibrate_threshold(
            model,
            &spec,
            &source(eps, sim)?,
            budget,
            batch,
            |_| b.inc(1)
        ))
        .with_context(|| format!("choosing the threshold of `{name}` on {}", path.display()))?;
        b.finish_and_clear();
        self.timings
            .push((format!("threshold {name}"), t.elapsed().as_secs_f64()));
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        adanav_sim::write_atomic(&file, serde_json::to_string_pretty(&point)?.as_bytes())
            .with_context(|| format!("writing {}", file.display()))?;
        Ok(point)
    }

    /// Stage 2: tau0 from the base model on val_seen episodes without reasoning.
    pub fn calibrate(&mut self, percentile: f64) -> anyhow::Result<Calibration> {
        let episodes = split_file(&self.cfg.data, "r2r", "val_seen");
        let n = self.cfg.calibration_episodes;
        let records = self.variant(
            "calibration_base",
            &episodes,
            n,
            Reasoning::None,
            None,
            ModeSetKind::All,
        )?;
        let mut cal = calibrate_tau0(&records, percentile, self.cfg.calibration_statistic)
            .context("calibrating tau0 on the base model's val_seen records")?;
        cal.model = Some(
            self.model
                .identity()
                .context("digesting the model's weights")?,
        );
        let dir = self.dir.join("calibration");
        std::fs::create_dir_all(&dir)?;
        cal.save(&dir.join(format!("p{percentile}_{CALIBRATION_FILE}")))?;
        Ok(cal)
    }

    /// Stage 3: trains the UAR block of arm `arm` (e.g. "main", "sigma_0.1") with `cfg`
    /// into `train/<arm>`, resuming a partial run; returns the run directory.
    pub fn train_arm(&mut self, arm: &str, cfg: &TrainConfig) -> anyhow::Result<PathBuf> {
        let (n, share) = (self.cfg.train_episodes, self.cfg.train_rxr_share);
        self.train_arm_on(arm, cfg, n, share)
    }

    /// [`Study::train_arm`] on the first `episodes` of the training mix with `rxr_share`
    /// RxR-style episodes (the data-scale and cross-dataset ablations).
    pub fn train_arm_on(
        &mut self,
        arm: &str,
        cfg: &TrainConfig,
        episodes: usize,
        rxr_share: f64,
    ) -> anyhow::Result<PathBuf> {
        let run = self.dir.join("train").join(arm);
        let done = load_meta(&run)
            .ok()
            .flatten()
            .map(|m| m.iterations_done)
            .unwrap_or(0);
        if done >= cfg.iterations {
            // The last point, where a process died between the checkpoint and its evaluation.
            self.heldout_point(arm, &run, done, cfg.trigger)?;
            return Ok(run);
        }
        std::fs::create_dir_all(&run)?;
        cfg.validate().context("checking the training config")?;
        let eps = mixed_train_episodes(&self.cfg.data, episodes, rxr_share)?;
        // Built once (it generates every house); the oracle's wrapper is rebuilt per call,
        // which is free (its per-slot state restarts at every episode).
        let source = match self.cfg.reasoning_text {
            ReasoningText::Model => TrainEnvs::Model(SimEnvSource::new(eps, self.sim_config())?),
            ReasoningText::Oracle { corrupt } => {
                // Recorded beside the block: its rollouts did not reason with the model's own
                // texts.
                let file = run.join(REASONING_TEXT_FILE);
                std::fs::write(&file, format!("{}\n", self.cfg.reasoning_text))
                    .with_context(|| format!("writing {}", file.display()))?;
                TrainEnvs::Oracle(OracleEnvSource::new(eps, self.sim_config())?, corrupt)
            }
        };
        let t = Instant::now();
        let b = bar(cfg.iterations as u64, &format!("train {arm}"));
        b.set_position(done as u64);
        let mut resume = done > 0;
        // A point the last process checkpointed but did not evaluate.
        if done > 0 {
            self.heldout_point(arm, &run, done, cfg.trigger)?;
        }
        loop {
            let opts = TrainOptions {
                run_dir: Some(&run),
                resume,
                max_iterations_this_call: Some(1),
            };
            let out = match &source {
                TrainEnvs::Model(envs) => train(&mut self.model, envs, cfg, opts),
                TrainEnvs::Oracle(envs, corrupt) => {
                    let mut m = OracleReasoner::with_corruption(&mut self.model, *corrupt);
                    train(&mut m, envs, cfg, opts)
                }
            }
            .with_context(|| format!("training arm `{arm}` (rerun with --resume)"))?;
            resume = true;
            b.set_position(out.iterations_done as u64);
            if let Some(l) = out.logs.last() {
                b.set_message(format!(
                    "lambda {:.2} return {:.2} SR {:.2}",
                    l.lambda, l.mean_return, l.success_rate
                ));
            }
            self.heldout_point(arm, &run, out.iterations_done, cfg.trigger)?;
            if out.iterations_done >= cfg.iterations {
                break;
            }
        }
        b.finish_and_clear();
        self.timings
            .push((format!("train {arm}"), t.elapsed().as_secs_f64()));
        Ok(run)
    }

    /// The held-out point of arm `arm` after `done` iterations, when `heldout_every`
    /// divides it and `train/<arm>/heldout.jsonl` lacks it: the checkpoint in `run`
    /// evaluated with the trigger the arm trains with (`kind`: AdaNav at the iteration's
    /// lambda for the main arm, the learned policy alone for w/o HP) on the first
    /// `heldout_episodes` val_seen episodes (`eval/heldout_<arm>_<done>`, resumable like
    /// every variant).
    fn heldout_point(
        &mut self,
        arm: &str,
        run: &Path,
        done: usize,
        kind: TriggerKind,
    ) -> anyhow::Result<()> {
        let every = self.cfg.heldout_every;
        // The two arms of the main table; the ablations' arms are compared at the end only.
        if every == 0 || !done.is_multiple_of(every) || !HELDOUT_ARMS.contains(&arm) {
            return Ok(());
        }
        let path = run.join(HELDOUT_FILE);
        let mut points = read_heldout(&path)?;
        if points.iter().any(|p| p.iteration == done) {
            return Ok(());
        }
        let policy = self.policy(run, kind)?;
        // The learned policy alone fuses nothing: its lambda is 0.
        let lambda = if kind == TriggerKind::AdaNav {
            policy.lambda
        } else {
            0.0
        };
        let episodes = split_file(&self.cfg.data, "r2r", "val_seen");
        let modes = self.cfg.train.modes.clone();
        let records = self.variant(
            &format!("heldout {arm} {done}"),
            &episodes,
            self.cfg.heldout_episodes,
            Reasoning::None,
            Some(policy),
            modes,
        )?;
        points.push(HeldoutPoint::of(done, lambda, &records));
        points.sort_by_key(|p| p.iteration);
        let text: String = points
            .iter()
            .map(|p| serde_json::to_string(p).map(|l| l + "\n"))
            .collect::<Result<_, _>>()?;
        adanav_sim::write_atomic(&path, text.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(())
    }

    /// The training run of arm `arm`: the committed one in `cfg.uar` when the config names
    /// one (checked to come from this model), else [`Study::train_arm`].
    pub fn trained_arm(&mut self, arm: &str, cfg: &TrainConfig) -> anyhow::Result<PathBuf> {
        let Some(dir) = self.cfg.uar.clone() else {
            return self.train_arm(arm, cfg);
        };
        let dir = crate::default_model::resolve_uar(&dir)?;
        let prov_path = dir.join(PROVENANCE_FILE);
        let text = std::fs::read_to_string(&prov_path).with_context(|| {
            format!(
                "reading {} (the committed UAR blocks; pass --retrain to train new ones)",
                prov_path.display()
            )
        })?;
        let prov: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("parsing {}", prov_path.display()))?;
        let id = self
            .model
            .identity()
            .context("digesting the model's weights")?;
        if prov.get("model_id") != Some(&id) {
            bail!(
                "{}: the committed UAR blocks were trained with another model than {} \
                 (field model_id): pass --retrain to train blocks for this one",
                prov_path.display(),
                self.cfg.checkpoint.display()
            );
        }
        let run = dir.join(arm);
        if load_meta(&run)
            .with_context(|| format!("reading {}", run.display()))?
            .is_none()
        {
            bail!("{} holds no checkpoint.json: pass --retrain", run.display());
        }
        Ok(run)
    }

    /// The trained policy of a run directory as an evaluation trigger of `kind`.
    pub fn policy(&self, run: &Path, kind: TriggerKind) -> anyhow::Result<LearnedPolicy> {
        Ok(LearnedPolicy::from_run(run, kind)
            .with_context(|| format!("reading {}", run.display()))?
            .0)
    }

    /// The training config of the main arm with a calibrated tau0.
    pub fn train_config(&self, cal: &Calibration) -> TrainConfig {
        let mut cfg = self.cfg.train.clone();
        cfg.seed = self.cfg.seed;
        cfg.prior = cal.apply(cfg.prior);
        cfg
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_training_mix_interleaves_the_two_styles_at_its_share() {
        let data = tempfile::tempdir().unwrap();
        let cfg = adanav_sim::dataset::DatasetConfig {
            train_episodes: 6,
            val_seen_episodes: 0,
            val_unseen_episodes: 1,
            train_houses: 1,
            val_unseen_houses: 1,
            ..adanav_sim::dataset::DatasetConfig::default()
        };
        adanav_sim::dataset::generate_dataset(&cfg, data.path(), &|_| {}).unwrap();
        let r2r = adanav_sim::read_episodes(&split_file(data.path(), "r2r", "train")).unwrap();
        let rxr = adanav_sim::read_episodes(&split_file(data.path(), "rxr", "train")).unwrap();
        let ids = |v: &[adanav_sim::Episode]| -> Vec<String> {
            v.iter().map(|e| e.episode_id.0.clone()).collect()
        };
        // Share 0: the R2R-style split's first n, unchanged.
        let only = mixed_train_episodes(data.path(), 4, 0.0).unwrap();
        assert_eq!(ids(&only), ids(&r2r.episodes[..4]));
        // Share 1/2 of 6: R2R, RxR, R2R, RxR, ...; each style in its own order, RxR ids
        // prefixed, instructions those of the RxR-style file.
        let mix = mixed_train_episodes(data.path(), 6, 0.5).unwrap();
        let want: Vec<String> = (0..3)
            .flat_map(|i| {
                [
                    r2r.episodes[i].episode_id.0.clone(),
                    format!("rxr-{}", rxr.episodes[i].episode_id.0),
                ]
            })
            .collect();
        assert_eq!(ids(&mix), want);
        assert_eq!(
            mix[1].instruction.instruction_text,
            rxr.episodes[0].instruction.instruction_text
        );
        // Share 1/3 of 6: every prefix holds floor(len / 3) RxR-style episodes.
        let third = mixed_train_episodes(data.path(), 6, 1.0 / 3.0).unwrap();
        for len in 1..=6 {
            let n = third[..len]
                .iter()
                .filter(|e| e.episode_id.0.starts_with("rxr-"))
                .count();
            assert_eq!(
                n,
                (len as f64 / 3.0 + 1e-9).floor() as usize,
                "prefix {len}"
            );
        }
        // More than a split holds, or a share outside [0, 1]: errors naming the problem.
        let e = mixed_train_episodes(data.path(), 20, 0.5).unwrap_err();
        assert!(format!("{e:#}").contains("train_episodes"), "{e:#}");
        assert!(mixed_train_episodes(data.path(), 2, 1.5).is_err());
    }
}
