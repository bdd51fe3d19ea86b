//! `adanav bench-pretrain`: the throughput of `adanav pretrain` on a phase config, in
//! examples per second, and where a batch's time goes (drawing and rendering the examples,
//! the frame encoder, the forward pass, the backward pass, the optimizer step). It trains a
//! few warm-up batches and then the measured ones in a throwaway run directory, exactly as
//! `adanav pretrain --max-batches` would (the same batches, seeds and code), so a rate
//! measured here is a rate of the real run.

use std::path::PathBuf;

use anyhow::Context;
use serde::Serialize;

use adanav_vla::pretrain::{pretrain, PretrainOptions, PretrainProgress, PretrainStages};

/// Arguments of `adanav bench-pretrain`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Pretraining config (TOML, as `adanav pretrain --config`; default: the defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Start from this checkpoint instead of the config's `init_from` (a phase config's
    /// `init_from` may name a retired checkpoint; the weights do not change the cost).
    #[arg(long = "init-from")]
    pub init_from: Option<PathBuf>,
    /// Episodes file (overrides the config's `episodes`).
    #[arg(long)]
    pub episodes: Option<PathBuf>,
    /// Expert trajectories to build (the first N episodes; building them is not timed).
    #[arg(long = "max-episodes", default_value_t = 120)]
    pub max_episodes: usize,
    /// Warm-up batches before the measured ones.
    #[arg(long, default_value_t = 2)]
    pub warmup: usize,
    /// Measured batches.
    #[arg(long, default_value_t = 12)]
    pub batches: usize,
    /// Write the result as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// What `--json` writes.
#[derive(Debug, Serialize)]
struct Report {
    config: Option<PathBuf>,
    threads: usize,
    examples_per_s: f64,
    positions_per_s: f64,
    padding_share: f64,
    stages: PretrainStages,
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut cfg = super::pretrain::read_config(args.config.as_ref())?;
    if let Some(e) = &args.episodes {
        cfg.episodes = e.clone();
    }
    if args.init_from.is_some() {
        cfg.init_from = args.init_from.clone();
    }
    cfg.max_episodes = Some(args.max_episodes);
    // Nothing of the throwaway run is kept: no checkpoint inside the measured batches.
    cfg.checkpoint_every = usize::MAX;
    cfg.log_every = usize::MAX;
    let dir = tempfile::tempdir().context("creating a throwaway run directory")?;
    let progress = |_: PretrainProgress| {};
    let call = |resume: bool, batches: usize| {
        pretrain(
            &cfg,
            &PretrainOptions {
                out: dir.path().to_path_buf(),
                resume,
                max_batches_this_call: Some(batches),
                progress: &progress,
                provenance: serde_json::json!({ "command": "adanav bench-pretrain" }),
            },
        )
    };
    let warm = call(false, args.warmup).context("warm-up batches")?;
    if warm.total_batches < args.warmup + args.batches {
        anyhow::bail!(
            "{} episodes give {} batches, fewer than --warmup {} + --batches {}: raise --max-episodes",
            args.max_episodes,
            warm.total_batches,
            args.warmup,
            args.batches
        );
    }
    let out = call(true, args.batches).context("measured batches")?;
    let s = out.stages;
    let train_s = s.build_s + s.vision_s + s.forward_s + s.backward_s + s.step_s;
    let report = Report {
        config: args.config.clone(),
        threads: rayon::current_num_threads(),
        examples_per_s: s.examples as f64 / train_s.max(1e-9),
        positions_per_s: s.positions as f64 / train_s.max(1e-9),
        padding_share: 1.0 - s.real_positions as f64 / s.positions.max(1) as f64,
        stages: s.clone(),
    };
    println!(
        "pretraining: {} batches, {} examples ({:.1} per batch), {} frames, {} positions ({:.1} % padding)",
        s.batches,
        s.examples,
        s.examples as f64 / s.batches.max(1) as f64,
        s.frames,
        s.positions,
        100.0 * report.padding_share
    );
    println!(
        "  {:.1} examples/s, {:.0} positions/s, {:.3} s per batch ({} threads)",
        report.examples_per_s,
        report.positions_per_s,
        train_s / s.batches.max(1) as f64,
        report.threads
    );
    for (name, t) in [
        ("examples and frames", s.build_s),
        ("frame encoder", s.vision_s),
        ("forward", s.forward_s),
        ("backward", s.backward_s),
        ("clip + AdamW", s.step_s),
    ] {
        println!(
            "  {name:<20} {:>7.3} s per batch  {:>5.1} %",
            t / s.batches.max(1) as f64,
            100.0 * t / train_s.max(1e-9)
        );
    }
    if let Some(p) = &args.json {
        let text = serde_json::to_string_pretty(&report)?;
        adanav_sim::write_atomic(p, text.as_bytes())
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
