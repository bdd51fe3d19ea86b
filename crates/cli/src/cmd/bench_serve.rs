//! `adanav bench-serve`: the navigation server under 1, 10 and 100 simulated robots on
//! loopback (steps/s, p50 / p99 step latency as the robots see it, errors), against the
//! in-process agent loop of `adanav eval --batch N` over the same episodes in the same
//! run, before and after the server's rows (the model, trigger and seed of both are the
//! same flags). Bounded: each row plays
//! `--episodes-per-robot` episodes per robot (at least `--min-episodes`).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

use adanav::EnvSource;
use adanav_model::SimEnvSource;
use adanav_serve::client::NavClient;
use adanav_serve::sim_robot::{quantile, run_sim_robots, FrameCodec};

use super::serve::{Loaded, ModelFlags, ServerFlags};

/// Arguments of `adanav bench-serve`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Robot counts, one row each.
    #[arg(long, value_delimiter = ',', default_value = "1,10,100")]
    pub robots: Vec<usize>,
    /// Episodes per robot in a row.
    #[arg(long, default_value_t = 2)]
    pub episodes_per_robot: usize,
    /// Fewest episodes in a row.
    #[arg(long, default_value_t = 8)]
    pub min_episodes: usize,
    /// Slots of the in-process baseline (`adanav eval --batch`).
    #[arg(long, default_value_t = 100)]
    pub baseline_batch: usize,
    /// Episodes file (default `<data>/r2r/<split>/<split>.json.gz`).
    #[arg(long)]
    pub episodes: Option<PathBuf>,
    /// Dataset split when --episodes is not given.
    #[arg(long, default_value = "val_unseen")]
    pub split: String,
    /// Dataset directory when --episodes is not given.
    #[arg(long, default_value = "data/default")]
    pub data: PathBuf,
    /// Milliseconds a batched round waits for the other robots' frames.
    #[arg(long, default_value_t = 5.0)]
    pub batch_wait_ms: f64,
    /// Write the rows as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    #[command(flatten)]
    pub model: ModelFlags,
}

#[derive(Debug, serde::Serialize)]
struct Row {
    robots: usize,
    episodes: usize,
    env_steps: u64,
    wall_s: f64,
    steps_per_s: f64,
    p50_ms: f64,
    p99_ms: f64,
    errors: u64,
}

/// In-process env steps/s of the agent loop over `eps` on `batch` slots.
fn baseline(
    flags: &ModelFlags,
    eps: &[adanav_sim::Episode],
    batch: usize,
) -> anyhow::Result<(u64, f64)> {
    let (model, agent, sim) = flags.load()?;
    let Loaded::Embedded(mut model) = model else {
        bail!("bench-serve measures the embedded model");
    };
    let source = SimEnvSource::new(eps.to_vec(), sim)?;
    let mut steps = 0u64;
    let t0 = Instant::now();
    let envs = (0..source.len()).map(|i| source.make(i).map(|e| (e, 0u64)));
    agent.run_stream(&mut *model, envs, batch, |_, r| {
        steps += r.record.steps.len() as u64;
        Ok(())
    })?;
    Ok((steps, t0.elapsed().as_secs_f64()))
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.robots.is_empty() || args.robots.contains(&0) {
        bail!("--robots: give positive robot counts, e.g. 1,10,100");
    }
    let most = args.robots.iter().copied().max().unwrap_or(1);
    let n_for = |r: usize| (r * args.episodes_per_robot).max(args.min_episodes);
    let all = super::sim_robot::episodes(
        args.episodes.as_deref(),
        &args.data,
        &args.split,
        Some(n_for(most)),
    )?;
    let base_eps = &all[..n_for(most).min(all.len())];
    eprintln!(
        "baseline: in-process agent loop, {} episodes on {} slots",
        base_eps.len(),
        args.baseline_batch
    );
    let (b_steps, b_wall) = baseline(&args.model, base_eps, args.baseline_batch)?;
    let base_rate = b_steps as f64 / b_wall.max(1e-9);

    let (model, agent, sim) = args.model.load()?;
    if !matches!(model, Loaded::Embedded(_)) {
        bail!("bench-serve measures the embedded model");
    }
    let flags = ServerFlags {
        listen: "127.0.0.1:0".parse()?,
        api_key_env: None,
        max_body_bytes: adanav_serve::server::DEFAULT_MAX_BODY,
        max_sessions: most + 8,
        idle_timeout_s: 300.0,
        batch_wait_ms: args.batch_wait_ms,
    };
    let cfg = flags.config(sim, format!("{:?}", agent.trigger))?;
    let rt = super::serve::runtime()?;
    let server = super::serve::start(&rt, model, agent, cfg, std::future::pending())?;
    let client = NavClient::new(
        &format!("http://{}", server.addr),
        None,
        Duration::from_secs(120),
    );
    let mut rows = Vec::new();
    for &r in &args.robots {
        let eps = all[..n_for(r).min(all.len())].to_vec();
        let n = eps.len();
        eprintln!("serve: {r} robots, {n} episodes");
        let errors_before = server.metrics.server_errors();
        let run = run_sim_robots(&client, eps, sim, r, FrameCodec::Png, |_, _| Ok(()))
            .with_context(|| format!("{r} robots"))?;
        rows.push(Row {
            robots: r,
            episodes: n,
            env_steps: run.env_steps,
            wall_s: run.wall_s,
            steps_per_s: run.env_steps as f64 / run.wall_s.max(1e-9),
            p50_ms: quantile(&run.latencies_ms, 0.5),
            p99_ms: quantile(&run.latencies_ms, 0.99),
            errors: server.metrics.server_errors() - errors_before,
        });
    }
    rt.block_on(server.shutdown())
        .context("stopping the server")?;
    // The baseline again: on a shared machine the load drifts during a run, so the ratio
    // is taken against the mean of the runs before and after the server's.
    eprintln!("baseline again, after the server's rows");
    let (b2_steps, b2_wall) = baseline(&args.model, base_eps, args.baseline_batch)?;
    let base_rate2 = b2_steps as f64 / b2_wall.max(1e-9);
    let base_mean = 0.5 * (base_rate + base_rate2);

    println!("| robots | episodes | env steps | wall s | steps/s | p50 ms | p99 ms | errors |");
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|");
    for r in &rows {
        println!(
            "| {} | {} | {} | {:.2} | {:.0} | {:.2} | {:.2} | {} |",
            r.robots,
            r.episodes,
            r.env_steps,
            r.wall_s,
            r.steps_per_s,
            r.p50_ms,
            r.p99_ms,
            r.errors
        );
    }
    println!(
        "in-process agent loop (adanav eval --batch {}), {} episodes: {} env steps in {:.2} s = {:.0} steps/s before, {:.2} s = {:.0} steps/s after the server's rows",
        args.baseline_batch,
        base_eps.len(),
        b_steps,
        b_wall,
        base_rate,
        b2_wall,
        base_rate2
    );
    if let Some(r) = rows.iter().find(|r| r.robots == most) {
        println!(
            "{} robots over HTTP / in-process (mean of before and after): {:.0} %",
            most,
            100.0 * r.steps_per_s / base_mean.max(1e-9)
        );
    }
    if let Some(p) = &args.json {
        let json = serde_json::json!({
            "rows": rows,
            "baseline": {"batch": args.baseline_batch, "episodes": base_eps.len(), "env_steps": b_steps, "wall_s": b_wall, "steps_per_s": base_rate, "wall_s_after": b2_wall, "steps_per_s_after": base_rate2},
        });
        std::fs::write(p, serde_json::to_string_pretty(&json)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
