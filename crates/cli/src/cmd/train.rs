//! `adanav train`: Heuristic-to-RL training of the UAR block (AdaNav Algorithm 1,
//! `adanav::train`) with a served VLM as the base model, over a training episodes file.
//!
//! The run directory holds the resolved config, `train_log.jsonl` (one line per iteration)
//! and atomic checkpoints. The trainer is called one iteration at a time so that progress
//! shows as it happens; each call resumes from the previous checkpoint, which the core
//! guarantees gives bit-identical parameters to one uninterrupted call. Ctrl-C (or a crash)
//! loses at most the iteration in flight: rerun the same command with `--resume`.

use std::path::PathBuf;

use anyhow::{bail, Context};

use adanav::calibrate::CALIBRATION_FILE;
use adanav::checkpoint::CHECKPOINT_FILE;
use adanav::{train, Calibration, TrainConfig, TrainOptions};
use adanav_model::{OpenAiModel, SimEnvSource};
use adanav_run::oracle_reasoning::{
    OracleEnvSource, OracleReasoner, ReasoningText, REASONING_TEXT_FILE,
};

use adanav_vla::GenerationConfig;

use super::eval::ModelArg;
use super::openai_args::{sim_config, OpenAiArgs};
use crate::pairing::Pairing;

/// Arguments of `adanav train`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Base model.
    #[arg(long, value_enum)]
    pub model: ModelArg,
    #[command(flatten)]
    pub openai: OpenAiArgs,
    /// Training episodes file (generated scenes, R2R-CE schema).
    #[arg(long)]
    pub episodes: PathBuf,
    /// The checkpoint, modes and decoding with --model embedded, unless --checkpoint or a
    /// config's `modes` say otherwise: `default` (models/vla-phase10, summary, instruction
    /// spans) or `vla-base` (the earlier default: all modes, free decoding).
    #[arg(long, value_enum, default_value = "default")]
    pub pairing: Pairing,
    /// Embedded-model checkpoint directory (with --model embedded; default: the pairing's).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// calibration.json from `adanav calibrate` (sets the prior's tau0).
    #[arg(long)]
    pub calibration: PathBuf,
    /// Training config (TOML, `adanav::TrainConfig`; omitted keys take their defaults; see
    /// configs/train.toml, every key at its default).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Iterations (overrides the config).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Rollouts per episode G (overrides the config).
    #[arg(long = "group-size")]
    pub group_size: Option<usize>,
    /// Root seed (overrides the config).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Run directory (config, train_log.jsonl, checkpoints).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in `--out` from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Whose reasoning text the rollouts reason with: `model` (its own), `oracle`
    /// (privileged ground truth: a reasoner of known value, to test the trigger's learning)
    /// or `oracle:Q` (the model's own with probability Q per call). Embedded model only.
    #[arg(long, default_value = "model", value_parser = crate::flags::parse_reasoning_text)]
    pub reasoning_text: ReasoningText,
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    // One process per output directory (its records and checkpoints would mix).
    let _lock = crate::lock::DirLock::acquire(&args.out)?;
    let (mut cfg, names_modes): (TrainConfig, bool) = match &args.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            let table: toml::Table =
                toml::from_str(&text).with_context(|| format!("parsing {}", p.display()))?;
            let names_modes = table.contains_key("modes");
            (
                toml::from_str(&text).with_context(|| format!("parsing {}", p.display()))?,
                names_modes,
            )
        }
        None => (TrainConfig::default(), false),
    };
    if !names_modes && matches!(args.model, ModelArg::Embedded) {
        cfg.modes = args.pairing.modes();
    }
    if let Some(n) = args.iterations {
        cfg.iterations = n;
    }
    if let Some(g) = args.group_size {
        cfg.group_size = g;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    let cal = Calibration::load(&args.calibration).with_context(|| {
        format!(
            "reading {} (run adanav calibrate)",
            args.calibration.display()
        )
    })?;
    cfg.prior = cal.apply(cfg.prior);
    cfg.validate().context("checking the training config")?;
    if !args.resume && args.out.join(CHECKPOINT_FILE).exists() {
        bail!(
            "{} already holds a training run; pass --resume to continue it or choose another --out",
            args.out.display()
        );
    }
    // Checked against the model before anything is written; then kept beside the block.
    let keep_calibration = |model_id: &serde_json::Value| -> anyhow::Result<()> {
        cal.check_model(model_id, &args.calibration)?;
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("creating {}", args.out.display()))?;
        cal.save(&args.out.join(CALIBRATION_FILE))?;
        Ok(())
    };

    match args.model {
        ModelArg::Embedded => {
            let checkpoint = args
                .checkpoint
                .clone()
                .unwrap_or_else(|| PathBuf::from(args.pairing.checkpoint()));
            let mut model = crate::default_model::load(&checkpoint)?;
            model.set_generation(GenerationConfig {
                instruction_spans: args.pairing.instruction_spans(),
                ..GenerationConfig::default()
            });
            keep_calibration(&model.identity().context("digesting the model's weights")?)?;
            let sim = model.sim_config();
            let loading = || format!("loading {}", args.episodes.display());
            match args.reasoning_text {
                ReasoningText::Model => {
                    let source =
                        SimEnvSource::from_file(&args.episodes, sim).with_context(loading)?;
                    train_loop(&mut model, &source, &cfg, &args)
                }
                ReasoningText::Oracle { corrupt } => {
                    eprintln!(
                        "training with {} reasoning texts (privileged ground truth)",
                        args.reasoning_text
                    );
                    // Recorded beside the block: its rollouts did not reason with the model's
                    // own texts.
                    std::fs::write(
                        args.out.join(REASONING_TEXT_FILE),
                        format!("{}\n", args.reasoning_text),
                    )
                    .with_context(|| format!("writing into {}", args.out.display()))?;
                    let source =
                        OracleEnvSource::from_file(&args.episodes, sim).with_context(loading)?;
                    let mut oracle = OracleReasoner::with_corruption(model, corrupt);
                    train_loop(&mut oracle, &source, &cfg, &args)
                }
            }
        }
        ModelArg::Openai => {
            if args.checkpoint.is_some() {
                bail!("--checkpoint needs --model embedded (the OpenAI backend's model is the server's)");
            }
            if args.reasoning_text.is_oracle() {
                bail!("--reasoning-text oracle needs --model embedded (it inserts texts into the embedded model's context)");
            }
            let ocfg = args.openai.resolve()?;
            keep_calibration(&ocfg.identity())?;
            let source = SimEnvSource::from_file(&args.episodes, sim_config(&ocfg))
                .with_context(|| format!("loading {}", args.episodes.display()))?;
            let mut model =
                OpenAiModel::new(ocfg).context("setting up the OpenAI-compatible backend")?;
            train_loop(&mut model, &source, &cfg, &args)
        }
    }
}

/// Runs the trainer one iteration per call, with a progress bar.
fn train_loop<M, S>(model: &mut M, source: &S, cfg: &TrainConfig, args: &Args) -> anyhow::Result<()>
where
    M: adanav::NavModel,
    S: adanav::EnvSource,
    S::Env: adanav::NavEnv<Obs = M::Obs>,
{
    let bar = indicatif::ProgressBar::new(cfg.iterations as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "train {bar:30} {pos}/{len} iterations  {msg}  [{elapsed_precise} < {eta_precise}]",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut resume = args.resume;
    let mut progressed = false;
    loop {
        let opts = TrainOptions {
            run_dir: Some(&args.out),
            resume,
            max_iterations_this_call: Some(1),
        };
        let out = train(model, source, cfg, opts).with_context(|| {
            let hint = crate::flags::resume_hint(
                &args.out.join(adanav::checkpoint::CHECKPOINT_FILE),
                args.resume,
                progressed,
            );
            format!("training on {}{hint}", args.episodes.display())
        })?;
        resume = true;
        progressed = true;
        bar.set_position(out.iterations_done as u64);
        if let Some(log) = out.logs.last() {
            bar.set_message(format!(
                "lambda {:.2}  return {:.3}  SR {:.2}  reasoning tokens/ep {:.1}",
                log.lambda, log.mean_return, log.success_rate, log.reasoning_tokens_per_episode
            ));
        }
        if out.iterations_done >= cfg.iterations {
            break;
        }
    }
    bar.finish();
    println!(
        "trained {} iterations; UAR block, optimizer state and train_log.jsonl in {}",
        cfg.iterations,
        args.out.display()
    );
    Ok(())
}
