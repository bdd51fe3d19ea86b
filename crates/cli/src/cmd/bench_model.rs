//! `adanav bench-model`: speed of the embedded model in the real agent loop on val_unseen
//! episodes, in one process so the ratios compare: model time of an action decision at
//! batch 1 (issue target: at most 5 ms on the 2-core reference machine), batched rollout
//! throughput in env steps/s without reasoning (target: at least 500 on 2 cores), and the
//! cost of a reasoning call (tokens decoded, time) when the agent reasons at every step.
//! Each measurement is a fresh `adanav eval`-style run into a temporary directory.
//!
//! Every measurement also reports what one call costs by kind — action calls (on the action
//! network) and reasoning calls (on the separate reasoner when the checkpoint has one):
//! prompt positions read, tokens decoded and milliseconds per call — and the fourth one
//! times a reasoning decision at batch 1. A served 7B VLM spends roughly 3-8x longer on a
//! ~100-token reasoning call than on an action call; these figures say where the embedded
//! pair sits.
//!
//! A shared machine's speed drifts by a factor of 1.5 within minutes (BENCHMARKS.md), so
//! `--repeats N` runs the three measurements in turns N times (round-robin, so each sees
//! the same drift) and reports the median, minimum and maximum of each figure; a single
//! run is one sample of that drift.

use std::path::PathBuf;

use anyhow::Context;
use serde::Serialize;

use adanav_run::{read_records, run_eval, AgentSpec, EvalOptions, Reasoning, StepThroughput};
use adanav_vla::{CallStats, EmbeddedModel, GenerationConfig};

/// Arguments of `adanav bench-model`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The checkpoint, modes and decoding measured (default: the default pairing, as
    /// `adanav eval` runs it).
    #[command(flatten)]
    pub model: crate::pairing::ModelChoice,
    /// Episodes file (default: the default dataset's val_unseen).
    #[arg(long, default_value = "data/default/r2r/val_unseen/val_unseen.json.gz")]
    pub episodes: PathBuf,
    /// Episodes per measurement. The batched ones stream them through `--batch` slots
    /// (continuous batching), so the fewer episodes per slot, the larger the share of the
    /// run spent draining the last, longest episodes with slots idle.
    #[arg(long, default_value_t = 96)]
    pub episodes_per_run: usize,
    /// Batch of the batched measurements.
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// Write the results as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Rounds of the three measurements, run in turns; the medians are the result.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub repeats: u32,
}

/// Median, minimum and maximum of one figure over the rounds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
struct Spread {
    median: f64,
    min: f64,
    max: f64,
}

impl Spread {
    /// `None` for no values; the median of an even count is the mean of the middle two.
    fn of(values: &[f64]) -> Option<Spread> {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let median = if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        };
        Some(Spread {
            median,
            min: v[0],
            max: v[n - 1],
        })
    }
}

impl std::fmt::Display for Spread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:.2} (min {:.2}, max {:.2})",
            self.median, self.min, self.max
        )
    }
}

/// One measurement's figures over all rounds.
#[derive(Serialize)]
struct Summary {
    what: String,
    batch: usize,
    reasoning: String,
    rounds: usize,
    env_steps_per_s: Option<Spread>,
    action_step_ms: Option<Spread>,
    reasoning_step_ms: Option<Spread>,
    slot_occupancy: Option<Spread>,
    /// Milliseconds per action call.
    action_call_ms: Option<Spread>,
    /// Prompt positions an action call reads.
    action_call_prompt: Option<Spread>,
    /// Milliseconds per reasoning call.
    reasoning_call_ms: Option<Spread>,
    /// Prompt positions a reasoning call reads.
    reasoning_call_prompt: Option<Spread>,
    /// Tokens a reasoning call decodes.
    reasoning_call_decoded: Option<Spread>,
    /// Millions of floating-point operations per action call (its frame's encoding
    /// included).
    action_call_mflops: Option<Spread>,
    /// Millions per reasoning call.
    reasoning_call_mflops: Option<Spread>,
    /// FLOPs per second inside the calls, as a share of one core's peak (each call's time
    /// is its thread's).
    action_peak_share: Option<Spread>,
    reasoning_peak_share: Option<Spread>,
}

/// Everything `--json` writes: every round's rows and the per-measurement spreads.
#[derive(Serialize)]
struct Report {
    /// One core's practical f32 peak, GFLOP/s (`adanav bench-gemm`'s 384 cube).
    peak_gflops: f64,
    rounds: Vec<Row>,
    summary: Vec<Summary>,
}

/// One of the three measurements.
#[derive(Clone, Copy)]
struct Measurement {
    what: &'static str,
    batch: usize,
    reasoning: Reasoning,
    /// `reasoning` as the reports write it.
    name: &'static str,
}

fn summarise(m: &Measurement, rows: &[&Row], peak_gflops: f64) -> Summary {
    // A figure with no decisions of its kind (NaN or zero calls) is not a sample.
    let pick = |f: &dyn Fn(&StepThroughput) -> Option<f64>| {
        Spread::of(
            &rows
                .iter()
                .filter_map(|r| f(&r.throughput))
                .collect::<Vec<_>>(),
        )
    };
    let per_call = |f: &dyn Fn(&CallStats) -> Option<f64>| {
        Spread::of(&rows.iter().filter_map(|r| f(&r.calls)).collect::<Vec<_>>())
    };
    let act = |f: fn(&adanav_vla::CallTotals) -> f64| {
        per_call(&move |c: &CallStats| (c.act.calls > 0).then(|| f(&c.act)))
    };
    let reason = |f: fn(&adanav_vla::CallTotals) -> f64| {
        per_call(&move |c: &CallStats| (c.reason.calls > 0).then(|| f(&c.reason)))
    };
    Summary {
        what: m.what.to_string(),
        batch: m.batch,
        reasoning: m.name.to_string(),
        rounds: rows.len(),
        env_steps_per_s: pick(&|t| Some(t.env_steps_per_s)),
        action_step_ms: pick(&|t| (t.decisions > t.reasoning_calls).then_some(t.action_step_ms)),
        reasoning_step_ms: pick(&|t| (t.reasoning_calls > 0).then_some(t.reasoning_step_ms)),
        slot_occupancy: pick(&|t| t.slot_occupancy),
        action_call_ms: act(|c| c.ms_per_call()),
        action_call_prompt: act(|c| c.prompt_per_call()),
        reasoning_call_ms: reason(|c| c.ms_per_call()),
        reasoning_call_prompt: reason(|c| c.prompt_per_call()),
        reasoning_call_decoded: reason(|c| c.generated_per_call()),
        action_call_mflops: act(|c| c.mflops_per_call()),
        reasoning_call_mflops: reason(|c| c.mflops_per_call()),
        action_peak_share: per_call(&move |c: &CallStats| {
            (c.act.calls > 0).then(|| peak_share(&c.act, peak_gflops))
        }),
        reasoning_peak_share: per_call(&move |c: &CallStats| {
            (c.reason.calls > 0).then(|| peak_share(&c.reason, peak_gflops))
        }),
    }
}

/// The FLOP rate inside calls as a share of `peak` GFLOP/s.
fn peak_share(c: &adanav_vla::CallTotals, peak: f64) -> f64 {
    c.flops as f64 / c.wall_s.max(1e-12) / 1e9 / peak
}

#[derive(Serialize)]
struct Row {
    /// Round, from 1.
    round: u32,
    what: String,
    batch: usize,
    reasoning: String,
    throughput: StepThroughput,
    /// Per-call costs of this round's calls.
    calls: CallStats,
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut model = crate::default_model::load(&args.model.checkpoint())?;
    let peak = super::bench_gemm::peak_gflops(0.5);
    println!("one core's f32 peak (384-cube product, engine kernel): {peak:.1} GFLOP/s");
    model.set_generation(GenerationConfig {
        instruction_spans: args.model.instruction_spans(),
        ..GenerationConfig::default()
    });
    let m = |what, batch, reasoning, name| Measurement {
        what,
        batch,
        reasoning,
        name,
    };
    let runs = [
        m("action decision latency", 1, Reasoning::None, "none"),
        m("batched rollouts", args.batch, Reasoning::None, "none"),
        m(
            "batched rollouts, reasoning at every step",
            args.batch,
            Reasoning::Always,
            "always",
        ),
        m("reasoning decision latency", 1, Reasoning::Always, "always"),
    ];
    let mut rows = Vec::new();
    for round in 1..=args.repeats {
        for run in &runs {
            rows.push(measure(&mut model, &args, round, run, peak)?);
        }
    }
    // Rows go round by round in `runs` order, so measurement j's are every len-th from j.
    let summary: Vec<Summary> = runs
        .iter()
        .enumerate()
        .map(|(j, run)| {
            let mine: Vec<&Row> = rows.iter().skip(j).step_by(runs.len()).collect();
            summarise(run, &mine, peak)
        })
        .collect();
    if args.repeats > 1 {
        println!("over {} rounds, median (min, max):", args.repeats);
        for s in &summary {
            println!("{} (batch {}, reasoning {}):", s.what, s.batch, s.reasoning);
            let show = |name: &str, v: &Option<Spread>| {
                if let Some(v) = v {
                    println!("  {name:<22} {v}");
                }
            };
            show("env steps/s", &s.env_steps_per_s);
            show("action decision, ms", &s.action_step_ms);
            show("reasoning decision, ms", &s.reasoning_step_ms);
            show("slots busy (share)", &s.slot_occupancy);
            show("ms per action call", &s.action_call_ms);
            show("action call reads", &s.action_call_prompt);
            show("ms per reasoning call", &s.reasoning_call_ms);
            show("reasoning call reads", &s.reasoning_call_prompt);
            show("reasoning call decodes", &s.reasoning_call_decoded);
            show("MFLOP per action call", &s.action_call_mflops);
            show("MFLOP per reasoning call", &s.reasoning_call_mflops);
            show("action: share of peak", &s.action_peak_share);
            show("reasoning: share of peak", &s.reasoning_peak_share);
        }
    }
    if let Some(p) = &args.json {
        let report = Report {
            peak_gflops: peak,
            rounds: rows,
            summary,
        };
        adanav_sim::write_atomic(p, serde_json::to_string_pretty(&report)?.as_bytes())
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

/// One measurement: a fresh eval-style run of `args.episodes_per_run` episodes.
fn measure(
    model: &mut EmbeddedModel,
    args: &Args,
    round: u32,
    run: &Measurement,
    peak: f64,
) -> anyhow::Result<Row> {
    let Measurement {
        what,
        batch,
        reasoning,
        name: rname,
    } = *run;
    let tmp = tempfile::tempdir().context("creating a temporary directory")?;
    let agent = AgentSpec {
        sim: model.sim_config(),
        ..AgentSpec::new(reasoning, args.model.modes(true), None)
    };
    let opts = EvalOptions {
        limit: Some(args.episodes_per_run),
        batch,
        ..EvalOptions::new(
            args.episodes.clone(),
            tmp.path().to_path_buf(),
            agent,
            serde_json::Value::Null,
        )
    };
    model.reset_call_stats();
    let summary = run_eval(model, &opts, |_| {})
        .with_context(|| format!("running {}", args.episodes.display()))?;
    let calls = model.call_stats();
    let records = read_records(&tmp.path().join("records.jsonl"))?;
    let mut t = StepThroughput::from_records(&records, summary.wall_s);
    t.slot_occupancy = Some(summary.slot_occupancy);
    println!(
        "{what} (batch {batch}, reasoning {rname}, round {round}):\n{}",
        t.table()
    );
    for (kind, c) in [("action", &calls.act), ("reasoning", &calls.reason)] {
        if c.calls > 0 {
            println!(
                "  {kind} calls: {} — {:.2} ms, {:.1} prompt positions read, {:.1} tokens decoded, {:.1} MFLOP per call ({:.0} % of one core's peak){}",
                c.calls,
                c.ms_per_call(),
                c.prompt_per_call(),
                c.generated_per_call(),
                c.mflops_per_call(),
                100.0 * peak_share(c, peak),
                if model.reasoner().is_some() && kind == "reasoning" {
                    " (separate reasoner)"
                } else {
                    ""
                }
            );
        }
    }
    Ok(Row {
        round,
        what: what.to_string(),
        batch,
        reasoning: rname.to_string(),
        throughput: t,
        calls,
    })
}

#[cfg(test)]
mod tests {
    use super::Spread;

    #[test]
    fn spread_takes_the_middle_value_and_skips_non_finite_ones() {
        let s = Spread::of(&[3.0, 1.0, f64::NAN, 2.0]).unwrap();
        assert_eq!((s.median, s.min, s.max), (2.0, 1.0, 3.0));
        let even = Spread::of(&[4.0, 1.0, 3.0, 2.0]).unwrap();
        assert_eq!((even.median, even.min, even.max), (2.5, 1.0, 4.0));
        assert_eq!(Spread::of(&[f64::NAN]), None);
        assert_eq!(Spread::of(&[]), None);
    }
}
