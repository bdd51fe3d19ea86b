//! `adanav bench-model`: speed of the embedded model in the real agent loop on val_unseen
//! episodes, in one process so the ratios compare: model time of an action decision at
//! batch 1 (issue target: at most 5 ms on the 2-core reference machine), batched rollout
//! throughput in env steps/s without reasoning (target: at least 500 on 2 cores), and the
//! cost of a reasoning call (tokens decoded, time) when the agent reasons at every step.
//! Each measurement is a fresh `adanav eval`-style run into a temporary directory.

use std::path::PathBuf;

use anyhow::Context;
use serde::Serialize;

use adanav::ModeSetKind;
use adanav_model::embedded::{EmbeddedModel, GenerationConfig};
use adanav_model::eval::{read_records, run_eval, EvalOptions, Reasoning, StepThroughput};
use adanav_model::ParserConfig;

/// Arguments of `adanav bench-model`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Embedded-model checkpoint directory.
    #[arg(long, default_value = super::eval::DEFAULT_CHECKPOINT)]
    pub checkpoint: PathBuf,
    /// Episodes file (default: the default dataset's val_unseen).
    #[arg(long, default_value = "data/default/r2r/val_unseen/val_unseen.json.gz")]
    pub episodes: PathBuf,
    /// Episodes per measurement.
    #[arg(long, default_value_t = 32)]
    pub episodes_per_run: usize,
    /// Batch of the batched measurements.
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// Write the results as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Decode reasoning clauses as instruction spans (as `adanav eval --instruction-spans`).
    #[arg(long)]
    pub instruction_spans: bool,
}

#[derive(Serialize)]
struct Row {
    what: String,
    batch: usize,
    reasoning: String,
    throughput: StepThroughput,
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut model = EmbeddedModel::from_checkpoint(&args.checkpoint)
        .with_context(|| format!("loading {}", args.checkpoint.display()))?;
    model.set_generation(GenerationConfig {
        instruction_spans: args.instruction_spans,
        ..GenerationConfig::default()
    });
    let runs = [
        ("action decision latency", 1, Reasoning::None, "none"),
        ("batched rollouts", args.batch, Reasoning::None, "none"),
        (
            "batched rollouts, reasoning at every step",
            args.batch,
            Reasoning::Always,
            "always",
        ),
    ];
    let mut rows = Vec::new();
    for (what, batch, reasoning, rname) in runs {
        let tmp = tempfile::tempdir().context("creating a temporary directory")?;
        let opts = EvalOptions {
            episodes: args.episodes.clone(),
            gt: None,
            out: tmp.path().to_path_buf(),
            reasoning,
            modes: ModeSetKind::All,
            limit: Some(args.episodes_per_run),
            batch,
            resume: false,
            seed: 0,
            parse_fallback: ParserConfig::default().fallback.action(),
            sim: model.sim_config(),
            policy: None,
            model_id: serde_json::Value::Null,
        };
        let summary = run_eval(&mut model, &opts, |_| {})
            .with_context(|| format!("running {}", args.episodes.display()))?;
        let records = read_records(&tmp.path().join("records.jsonl"))?;
        let t = StepThroughput::from_records(&records, summary.wall_s);
        println!("{what} (batch {batch}, reasoning {rname}):\n{}", t.table());
        rows.push(Row {
            what: what.to_string(),
            batch,
            reasoning: rname.to_string(),
            throughput: t,
        });
    }
    if let Some(p) = &args.json {
        adanav_sim::write_atomic(p, serde_json::to_string_pretty(&rows)?.as_bytes())
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
