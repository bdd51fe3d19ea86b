//! `adanav calibrate`: estimate the uncertainty prior's tau0 (AdaNav Eq. 8) as a percentile
//! of the per-episode maxima of H_score (the running mean of action entropy the prior
//! reads; `--statistic step-entropy` for the step entropy itself) over validation episodes
//! run without reasoning, and save it as `calibration.json` beside the model / run.
//!
//! Two steps, so that the expensive part is an ordinary, resumable evaluation run:
//! `adanav eval ... --reasoning none --limit 1000 --out runs/base`, then
//! `adanav calibrate --records runs/base/records.jsonl --out runs/base`.

use std::path::PathBuf;

use anyhow::{bail, Context};

use adanav::calibrate::CALIBRATION_FILE;
use adanav::{calibrate_tau0, CalibrationStatistic};
use adanav_run::read_records;

/// Arguments of `adanav calibrate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// records.jsonl of a run without reasoning (`adanav eval --reasoning none`).
    #[arg(long)]
    pub records: PathBuf,
    /// Percentile of the per-episode maxima (numpy's linear interpolation).
    #[arg(long, default_value_t = 85.0)]
    pub percentile: f64,
    /// Per-step value whose per-episode maxima are used: h-score (the prior's input, the
    /// running mean of step entropies) or step-entropy.
    #[arg(long, value_enum, default_value_t = Statistic::HScore)]
    pub statistic: Statistic,
    /// Use only the first N episodes of the file (the paper uses 1,000).
    #[arg(long, default_value_t = 1000)]
    pub episodes: usize,
    /// Directory to write calibration.json into.
    #[arg(long)]
    pub out: PathBuf,
}

/// `--statistic` values.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum Statistic {
    /// Running mean of the step entropies so far (the prior's H_score).
    HScore,
    /// The step entropy itself.
    StepEntropy,
}

impl From<Statistic> for CalibrationStatistic {
    fn from(s: Statistic) -> Self {
        match s {
            Statistic::HScore => CalibrationStatistic::HScore,
            Statistic::StepEntropy => CalibrationStatistic::StepEntropy,
        }
    }
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    if !args.records.is_file() {
        bail!(
            "--records {}: no such file (the records.jsonl of `adanav eval --reasoning none \
             --out DIR`)",
            args.records.display()
        );
    }
    let mut records = read_records(&args.records)
        .with_context(|| format!("reading {}", args.records.display()))?;
    if let Some(r) = records.iter().find(|r| r.total_reasoning_calls() > 0) {
        bail!(
            "{}: episode {} reasoned {} times; tau0 must be calibrated on a run without \
             reasoning (adanav eval --reasoning none)",
            args.records.display(),
            r.episode_id,
            r.total_reasoning_calls()
        );
    }
    records.truncate(args.episodes);
    let mut cal = calibrate_tau0(&records, args.percentile, args.statistic.into())
        .with_context(|| format!("calibrating tau0 from {}", args.records.display()))?;
    // The model of the run (its run.json beside the records), so that the calibration is
    // not used with another model's entropies.
    if let Some(run) = args.records.parent().map(|d| d.join("run.json")) {
        if run.is_file() {
            let text = std::fs::read_to_string(&run)
                .with_context(|| format!("reading {}", run.display()))?;
            let v: serde_json::Value = serde_json::from_str(&text)
                .with_context(|| format!("parsing {}", run.display()))?;
            cal.model = v.get("model").cloned();
        }
    }
    let path = args.out.join(CALIBRATION_FILE);
    cal.save(&path)
        .with_context(|| format!("writing {}", path.display()))?;
    println!(
        "tau0 = {:.6} nats: {}th percentile ({}) of the per-episode maximum {} over {} \
         episodes ({} without entropies skipped) -> {}",
        cal.tau0,
        cal.percentile,
        cal.interpolation,
        cal.statistic.name(),
        cal.episodes,
        cal.skipped,
        path.display()
    );
    Ok(())
}
