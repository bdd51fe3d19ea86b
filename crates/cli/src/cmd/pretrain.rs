//! `adanav pretrain`: behaviour cloning (with DAgger-style perturbations) of the embedded
//! VLA on expert trajectories with oracle reasoning texts (`adanav_vla::pretrain`).
//! Writes a checkpoint directory (model.safetensors, config.json, tokenizer.json,
//! pretrain_log.jsonl, optimizer state); Ctrl-C loses at most the batches since the last
//! checkpoint: rerun the same command with `--resume`.

use std::path::PathBuf;

use anyhow::Context;

use adanav_vla::pretrain::{pretrain, PretrainConfig, PretrainOptions, PretrainProgress};

/// Arguments of `adanav pretrain`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Pretraining config (TOML; omitted keys take their defaults; see configs/pretrain.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Episodes file to learn from (overrides the config's `episodes`).
    #[arg(long)]
    pub episodes: Option<PathBuf>,
    /// Use only the first N episodes (overrides the config).
    #[arg(long = "max-episodes")]
    pub max_episodes: Option<usize>,
    /// Epochs (overrides the config).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Root seed (overrides the config).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Checkpoint directory to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in `--out`.
    #[arg(long)]
    pub resume: bool,
    /// Stop after this many batches in this call (the run stays resumable).
    #[arg(long = "max-batches")]
    pub max_batches: Option<usize>,
}

/// Reads a pretraining config file (defaults when `None`).
pub fn read_config(path: Option<&PathBuf>) -> anyhow::Result<PretrainConfig> {
    Ok(match path {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str(&text).with_context(|| format!("parsing {}", p.display()))?
        }
        None => PretrainConfig::default(),
    })
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    // One process per output directory (its records and checkpoints would mix).
    let _lock = crate::lock::DirLock::acquire(&args.out)?;
    let mut cfg = read_config(args.config.as_ref())?;
    if let Some(e) = &args.episodes {
        cfg.episodes = e.clone();
    }
    if args.max_episodes.is_some() {
        cfg.max_episodes = args.max_episodes;
    }
    if let Some(n) = args.epochs {
        cfg.epochs = n;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    let command: Vec<String> = std::env::args().collect();
    let provenance = serde_json::json!({
        "command": command.join(" "),
        "adanav_version": env!("CARGO_PKG_VERSION"),
    });
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix} {bar:30} {pos}/{len}  {msg}  [{elapsed_precise} < {eta_precise}]",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    // Whether this call trained a batch before any failure (see `flags::resume_hint`).
    let progressed = std::sync::atomic::AtomicBool::new(false);
    let progress = |p: PretrainProgress| match p {
        PretrainProgress::Rollouts(done, total) => {
            bar.set_prefix("expert rollouts");
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        }
        PretrainProgress::Batch {
            done,
            total,
            action_loss,
            reason_loss,
        } => {
            progressed.store(true, std::sync::atomic::Ordering::Relaxed);
            if bar.length() != Some(total as u64) {
                bar.set_prefix("pretrain");
                bar.set_length(total as u64);
                bar.reset_eta();
            }
            bar.set_position(done as u64);
            bar.set_message(format!(
                "action CE {action_loss:.3}  reasoning CE {reason_loss:.3}"
            ));
        }
    };
    let opts = PretrainOptions {
        out: args.out.clone(),
        resume: args.resume,
        max_batches_this_call: args.max_batches,
        progress: &progress,
        provenance,
    };
    let out = pretrain(&cfg, &opts).with_context(|| {
        let hint = crate::flags::resume_hint(
            &args.out.join(adanav_vla::pretrain::STATE_FILE),
            args.resume,
            progressed.load(std::sync::atomic::Ordering::Relaxed),
        );
        format!("pretraining into {}{hint}", args.out.display())
    })?;
    bar.finish();
    println!(
        "{} {}/{} batches over {} trajectories in {:.1} s (all calls); checkpoint in {}",
        if out.finished { "finished:" } else { "paused:" },
        out.batches_done,
        out.total_batches,
        out.trajectories,
        out.wall_s,
        args.out.display()
    );
    Ok(())
}
