//! `adanav eval`: run the AdaNav agent loop with a base model over an episodes file, write
//! `records.jsonl` as episodes finish (`--resume` continues a run), score with the VLN-CE
//! metrics and report throughput (see `adanav_run::eval_run`). `--model openai` drives any
//! OpenAI-compatible server (docs/SERVING.md); `--model embedded` runs the embedded model, and with
//! `--reasoning-text oracle` it reasons with the oracle's texts (a diagnostic ceiling,
//! `adanav_run::oracle_reasoning`).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::ValueEnum;

use adanav::{Calibration, ModeSetKind, PriorConfig, TriggerKind};
use adanav_model::SimEnvSource;
use adanav_model::{OpenAiModel, ParserConfig};
use adanav_run::budget::{calibrate_threshold, BudgetPoint};
use adanav_run::oracle_reasoning::{OracleEnvSource, OracleReasoner, ReasoningText};
use adanav_run::StepThroughput;
use adanav_run::{
    run_eval, run_eval_in, write_throughput, AgentSpec, EvalOptions, EvalRunError, LearnedPolicy,
    Reasoning, Throughput,
};
use adanav_vla::GenerationConfig;

use super::openai_args::{sim_config, OpenAiArgs};

use crate::flags::{parse_reasoning_text, PriorUnitsArg, BUDGET_FILE};
use crate::pairing::ModelChoice;

/// Base model.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ModelArg {
    /// An OpenAI-compatible server (vLLM, SGLang, llama.cpp, Ollama).
    Openai,
    /// The embedded VLA on the CPU (the host inference engine; candle for training), from
    /// --checkpoint or the default pairing.
    Embedded,
}

/// Arguments of `adanav eval`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Base model.
    #[arg(long, value_enum)]
    pub model: ModelArg,
    #[command(flatten)]
    pub openai: OpenAiArgs,
    /// Episodes file (R2R-CE / RxR-CE `.json.gz`, generated scenes); default
    /// `<data>/r2r/<split>/<split>.json.gz`.
    #[arg(long)]
    pub episodes: Option<PathBuf>,
    /// Dataset split when --episodes is not given.
    #[arg(long, default_value = "val_unseen")]
    pub split: String,
    /// Dataset directory (`adanav generate --out`) when --episodes is not given.
    #[arg(long, default_value = "data/default")]
    pub data: PathBuf,
    #[command(flatten)]
    pub choice: ModelChoice,
    /// gt file (default: `<episodes>_gt.json.gz` beside the episodes file).
    #[arg(long)]
    pub gt: Option<PathBuf>,
    #[command(flatten)]
    pub trigger: TriggerFlags,
    /// Only the first N episodes.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Episodes in flight at once.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Root seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory (records.jsonl, metrics.json, throughput.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue a run: skip the episodes already in DIR/records.jsonl.
    #[arg(long)]
    pub resume: bool,
    /// Whose reasoning text enters the context: `model` (its own, generated), `oracle`
    /// (the oracle's at that pose: privileged ground truth, a diagnostic of how much
    /// reasoning can carry, not a result; embedded model only) or `oracle:Q` (each call's
    /// text the model's own with probability Q, else the oracle's: a reasoner of known,
    /// adjustable value).
    #[arg(long, default_value = "model", value_parser = parse_reasoning_text)]
    pub reasoning_text: ReasoningText,
    /// A calls budget for a prior / learned / adanav trigger: its threshold (see
    /// --threshold) is chosen on --budget-split so that it reasons B times per episode
    /// there; the search is written to `<out>/budget.json` (embedded model only).
    #[arg(long, value_name = "B", conflicts_with = "threshold")]
    pub budget: Option<f64>,
    /// Split the budget's threshold is chosen on (tune on val_seen, test on val_unseen).
    #[arg(long, default_value = "val_seen")]
    pub budget_split: String,
    /// Episodes of --budget-split the threshold is chosen on (its first N).
    #[arg(long, default_value_t = 200)]
    pub budget_episodes: usize,
}

/// The R2R-style episodes file of `split` in a generated dataset directory.
fn split_file(data: &Path, split: &str) -> PathBuf {
    data.join("r2r")
        .join(split)
        .join(format!("{split}.json.gz"))
}

/// The R2R-style splits of dataset `data` that have their episodes file, sorted.
fn existing_splits(data: &Path) -> Vec<String> {
    let mut have: Vec<String> = std::fs::read_dir(data.join("r2r"))
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|name| split_file(data, name).is_file())
        .collect();
    have.sort();
    have
}

/// Sets `opts.agent.policy`'s threshold for `args.budget`: read from `<out>/budget.json` when
/// resuming a run that has one, else searched on the budget split with `model` over
/// envs from `make_source` and written there.
fn apply_budget<M, S>(
    model: &mut M,
    opts: &mut EvalOptions,
    args: &Args,
    make_source: impl FnOnce(Vec<adanav_sim::Episode>, adanav_model::SimEnvConfig) -> adanav::Result<S>,
) -> anyhow::Result<()>
where
    M: adanav::NavModel,
    S: adanav::EnvSource,
    S::Env: adanav::NavEnv<Obs = M::Obs>,
{
    let Some(budget) = args.budget else {
        return Ok(());
    };
    let file = args.out.join(BUDGET_FILE);
    let point: BudgetPoint = if args.resume && file.is_file() {
        let text = std::fs::read_to_string(&file)
            .with_context(|| format!("reading {}", file.display()))?;
        let p: BudgetPoint = serde_json::from_str(&text)
            .with_context(|| format!("parsing {} (delete it to search again)", file.display()))?;
        if p.budget != budget {
            bail!(
                "{} holds the threshold of budget {}, not {budget}: resume with --budget {} or \
                 choose another --out",
                file.display(),
                p.budget,
                p.budget
            );
        }
        p
    } else {
        let split = &args.budget_split;
        let path = split_file(&args.data, split);
        if !path.is_file() {
            bail!(
                "--budget-split {split}: {} does not exist (generate the dataset with adanav \
                 generate --out {})",
                path.display(),
                args.data.display()
            );
        }
        let mut episodes = adanav_sim::read_episodes(&path)
            .with_context(|| format!("reading {}", path.display()))?
            .episodes;
        episodes.truncate(args.budget_episodes);
        let n = episodes.len();
        let source = make_source(episodes, opts.agent.sim)
            .with_context(|| format!("loading {}", path.display()))?;
        eprintln!("choosing the threshold for {budget} calls/episode on {n} {split} episodes");
        let p = calibrate_threshold(model, &opts.agent, &source, budget, opts.batch, |l| {
            eprintln!("{l}")
        })
        .with_context(|| format!("choosing the budget threshold on {}", path.display()))?;
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("creating {}", args.out.display()))?;
        write_json(&file, &p)?;
        p
    };
    eprintln!(
        "budget {budget}: threshold {:.6} ({:.2} calls/episode on the calibration episodes)",
        point.threshold, point.calls_per_episode
    );
    match opts.agent.policy.as_mut() {
        Some(p) => p.threshold = Some(point.threshold),
        None => bail!("--budget needs --reasoning prior, learned or adanav"),
    }
    Ok(())
}

/// The trigger flags (`--reasoning` with `--uar` / `--calibration` / `--prior-units`),
/// shared by `eval`, `serve`, `robot` and `bench-serve`.
#[derive(clap::Args, Debug, Clone)]
pub struct TriggerFlags {
    /// When to reason: none, always, every-N (decision steps), random-P, or a lambda-based
    /// trigger: prior ("w/o RL", needs --calibration or --uar), learned ("w/o HP", needs
    /// --uar) or adanav (the trained fused policy, needs --uar).
    #[arg(long, default_value = "none")]
    pub reasoning: String,
    /// Training run directory (`adanav train --out`): its UAR block, prior and modes.
    #[arg(long)]
    pub uar: Option<PathBuf>,
    /// calibration.json (tau0) for --reasoning prior without --uar.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Units of the prior's delta and sigma with --calibration (a trained run's own prior
    /// is used as trained).
    #[arg(long, value_enum, default_value = "spread")]
    pub prior_units: PriorUnitsArg,
    /// An operating point of a prior / learned / adanav trigger: reason when p_final's
    /// reasoning mass reaches T (in (0, 1]) instead of at the argmax.
    #[arg(long, value_name = "T")]
    pub threshold: Option<f64>,
}

impl TriggerFlags {
    /// The trigger and the modes (a trained run's own modes replace `modes`).
    pub fn resolve(
        &self,
        modes: ModeSetKind,
    ) -> anyhow::Result<(Reasoning, Option<LearnedPolicy>, ModeSetKind)> {
        let (r, mut policy, modes) = trigger_from_flags(
            &self.reasoning,
            self.uar.as_deref(),
            self.calibration.as_deref(),
            modes,
            self.prior_units,
        )?;
        if let Some(t) = self.threshold {
            if !(t > 0.0 && t <= 1.0) {
                bail!("--threshold {t}: must lie in (0, 1] (a share of p_final's mass)");
            }
            match policy.as_mut() {
                Some(p) => p.threshold = Some(t),
                None => bail!(
                    "--threshold needs a trigger that scores its decisions (--reasoning prior, \
                     learned or adanav), not --reasoning {}",
                    self.reasoning
                ),
            }
        }
        Ok((r, policy, modes))
    }

    /// `--calibration` must come from the model evaluated (when the file records its model).
    pub fn check_calibration(&self, model_id: &serde_json::Value) -> anyhow::Result<()> {
        if let Some(p) = &self.calibration {
            Calibration::load(p)
                .with_context(|| format!("reading {}", p.display()))?
                .check_model(model_id, p)?;
        }
        Ok(())
    }
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let episodes = args
        .episodes
        .clone()
        .unwrap_or_else(|| split_file(&args.data, &args.split));
    if !episodes.is_file() {
        if args.episodes.is_some() {
            bail!("--episodes {}: no such file", episodes.display());
        }
        let have = existing_splits(&args.data);
        bail!(
            "--split {}: {} does not exist ({}): generate the dataset with `adanav generate \
             --out {}`, or pass --episodes FILE",
            args.split,
            episodes.display(),
            if have.is_empty() {
                format!("{} holds no dataset", args.data.display())
            } else {
                format!(
                    "the splits in {} are {}",
                    args.data.display(),
                    have.join(", ")
                )
            },
            args.data.display()
        );
    }
    // One process per output directory (its records and checkpoints would mix).
    let _lock = crate::lock::DirLock::acquire(&args.out)?;
    let embedded = matches!(args.model, ModelArg::Embedded);
    let (reasoning, policy, modes) = args.trigger.resolve(args.choice.modes(embedded))?;
    let agent = AgentSpec {
        seed: args.seed,
        ..AgentSpec::new(reasoning, modes, policy)
    };
    let mut opts = EvalOptions {
        gt: args.gt.clone(),
        limit: args.limit,
        batch: args.batch,
        resume: args.resume,
        ..EvalOptions::new(
            episodes.clone(),
            args.out.clone(),
            agent,
            serde_json::Value::Null,
        )
    };
    if let ModelArg::Embedded = args.model {
        let mut model = crate::default_model::load(&args.choice.checkpoint())?;
        model.set_generation(GenerationConfig {
            instruction_spans: args.choice.instruction_spans(),
            ..GenerationConfig::default()
        });
        opts.agent.sim = model.sim_config();
        opts.agent.parse_fallback = ParserConfig::default().fallback.action();
        opts.model_id = model.identity().context("digesting the model's weights")?;
        args.trigger.check_calibration(&opts.model_id)?;
        let eval_context = || eval_failed(format!("evaluating {}", episodes.display()));
        let summary = match args.reasoning_text {
            ReasoningText::Model => {
                apply_budget(&mut model, &mut opts, &args, SimEnvSource::new)?;
                run_eval(&mut model, &opts, |p| eprintln!("{p}")).map_err(eval_context())?
            }
            ReasoningText::Oracle { corrupt } => {
                eprintln!(
                    "reasoning with the oracle's texts (privileged ground truth{}): a \
                     diagnostic ceiling, not a result of the model",
                    if corrupt > 0.0 {
                        format!(", each replaced by the model's own with probability {corrupt}")
                    } else {
                        String::new()
                    }
                );
                opts.model_id = args.reasoning_text.mark_model_id(opts.model_id);
                let mut oracle = OracleReasoner::with_corruption(model, corrupt);
                apply_budget(&mut oracle, &mut opts, &args, OracleEnvSource::new)?;
                run_eval_in(
                    &mut oracle,
                    &opts,
                    |p| eprintln!("{p}"),
                    OracleEnvSource::new,
                )
                .map_err(eval_context())?
            }
        };
        if let Some(r) = &summary.report {
            print!("{}", r.table());
        }
        // The per-step details (entropies, reasoning, timings) live in records.jsonl.
        let records = adanav_run::read_records(&args.out.join("records.jsonl"))?;
        print_reasoning(&records);
        if summary.skipped == 0 {
            let mut t = StepThroughput::from_records(&records, summary.wall_s);
            t.slot_occupancy = Some(summary.slot_occupancy);
            write_json(&args.out.join("throughput.json"), &t)?;
            print!("{}", t.table());
        }
        println!(
            "episodes run {}, skipped (resumed) {}, parse failures in records {}",
            summary.ran, summary.skipped, summary.parse_failures
        );
        return Ok(());
    }
    args.choice.check_served()?;
    if args.budget.is_some() {
        bail!("--budget needs --model embedded (pass --threshold for a served model)");
    }
    if args.reasoning_text.is_oracle() {
        bail!("--reasoning-text oracle needs --model embedded (it inserts texts into the embedded model's context)");
    }
    let cfg = args.openai.resolve()?;
    opts.agent.sim = sim_config(&cfg);
    opts.agent.parse_fallback = cfg.parser.fallback.action();
    opts.model_id = cfg.identity();
    args.trigger.check_calibration(&opts.model_id)?;
    let mut model = OpenAiModel::new(cfg).context("setting up the OpenAI-compatible backend")?;
    let summary = run_eval(&mut model, &opts, |p| eprintln!("{p}"))
        .map_err(eval_failed(format!("evaluating {}", episodes.display())))?;
    let t = Throughput::new(summary.ran, summary.wall_s, model.stats());
    write_throughput(&args.out, &t)?;
    if let Some(r) = &summary.report {
        print!("{}", r.table());
    }
    println!(
        "episodes run {}, skipped (resumed) {}, parse failures in records {}",
        summary.ran, summary.skipped, summary.parse_failures
    );
    print!("{}", t.table());
    Ok(())
}

/// Reasoning calls and tokens per episode, by mode.
fn print_reasoning(records: &[adanav_eval::EpisodeRecord]) {
    let n = records.len().max(1) as f64;
    let calls: u64 = records
        .iter()
        .map(|r| r.total_reasoning_calls() as u64)
        .sum();
    let tokens: u64 = records.iter().map(|r| r.reasoning_tokens).sum();
    let steps: usize = records
        .iter()
        .map(|r| r.steps.iter().filter(|s| s.action_text.is_some()).count())
        .sum();
    let mut by_mode = std::collections::BTreeMap::new();
    for r in records {
        for (m, c) in &r.reasoning_calls {
            *by_mode.entry(m.name()).or_insert(0u64) += *c as u64;
        }
    }
    let modes: Vec<String> = by_mode
        .iter()
        .map(|(m, c)| format!("{m} {:.2}", *c as f64 / n))
        .collect();
    println!(
        "reasoning: {:.2} calls/episode ({}), {:.1} reasoning tokens/episode, {:.1} decisions/episode",
        calls as f64 / n,
        if modes.is_empty() { "none".to_string() } else { modes.join(", ") },
        tokens as f64 / n,
        steps as f64 / n
    );
}

fn write_json<T: serde::Serialize>(path: &std::path::Path, v: &T) -> anyhow::Result<()> {
    let json = serde_json::to_string_pretty(v)?;
    adanav_sim::write_atomic(path, json.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// The trigger of `--reasoning` (with `--uar` / `--calibration`) and the modes, as
/// `adanav eval` and `adanav serve` take them.
pub(crate) fn trigger_from_flags(
    reasoning: &str,
    uar: Option<&Path>,
    calibration: Option<&Path>,
    modes: ModeSetKind,
    prior_units: PriorUnitsArg,
) -> anyhow::Result<(Reasoning, Option<LearnedPolicy>, ModeSetKind)> {
    let mut modes = modes;
    Ok(match reasoning {
        "prior" | "learned" | "adanav" => {
            let (policy, trained_modes) = learned_policy(reasoning, uar, calibration, prior_units)?;
            if let Some(m) = trained_modes {
                modes = m;
            }
            (Reasoning::None, Some(policy), modes)
        }
        other => {
            let r: Reasoning = other.parse().map_err(|e: String| {
                anyhow::anyhow!(
                    "--reasoning {e}; the triggers that score their decisions are prior \
                     (with --calibration or --uar), learned and adanav (with --uar)"
                )
            })?;
            (r, None, modes)
        }
    })
}

/// The lambda-based trigger of `--reasoning prior|learned|adanav`, and the modes the UAR
/// block was trained with (which then replace `--modes`).
fn learned_policy(
    reasoning: &str,
    uar: Option<&Path>,
    calibration: Option<&Path>,
    prior_units: PriorUnitsArg,
) -> anyhow::Result<(LearnedPolicy, Option<ModeSetKind>)> {
    let kind = match reasoning {
        "prior" => TriggerKind::PriorOnly,
        "learned" => TriggerKind::LearnedOnly,
        _ => TriggerKind::AdaNav,
    };
    if let Some(dir) = uar {
        let (policy, modes) = LearnedPolicy::from_run(dir, kind)
            .with_context(|| format!("reading the training run {}", dir.display()))?;
        return Ok((policy, Some(modes)));
    }
    match (kind, calibration) {
        (TriggerKind::PriorOnly, Some(p)) => {
            let cal = Calibration::load(p)
                .with_context(|| format!("reading {} (run adanav calibrate)", p.display()))?;
            let units = match prior_units {
                PriorUnitsArg::Spread => PriorConfig::in_spreads(),
                PriorUnitsArg::Nats => PriorConfig::default(),
            };
            let prior = cal.apply(units);
            prior.validate().with_context(|| {
                format!(
                    "{} (recalibrate with this version, or pass --prior-units nats)",
                    p.display()
                )
            })?;
            Ok((LearnedPolicy::prior_only(prior), None))
        }
        _ => bail!(
            "--reasoning {} needs --uar <adanav train run directory>{}",
            reasoning,
            if kind == TriggerKind::PriorOnly {
                " or --calibration <calibration.json>"
            } else {
                ""
            }
        ),
    }
}

/// The error of a failed evaluation in `what`, with the resume hint only where resuming can
/// continue it (not after a refused input or a refused resume).
pub(crate) fn eval_failed(what: String) -> impl FnOnce(EvalRunError) -> anyhow::Error {
    move |e| {
        let hint = e.resume_hint();
        anyhow::Error::new(e).context(format!("{what}{hint}"))
    }
}
