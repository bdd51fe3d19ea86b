//! `adanav sim-robot`: simulated robots over HTTP (adanav_serve::sim_robot). The embedded
//! simulator plays episodes against a running `adanav serve`, one or many robots at once, a
//! frame per primitive, and writes `records.jsonl` as `adanav eval` would (the same records,
//! timings aside, for the same model, trigger and seed).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context};

use adanav_serve::client::NavClient;
use adanav_serve::sim_robot::{quantile, run_sim_robots, sim_config, FrameCodec};

/// Arguments of `adanav sim-robot`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The server, e.g. http://127.0.0.1:8080.
    #[arg(long)]
    pub server: String,
    /// Environment variable holding the server's bearer token.
    #[arg(long)]
    pub api_key_env: Option<String>,
    /// Episodes file (default `<data>/r2r/<split>/<split>.json.gz`).
    #[arg(long)]
    pub episodes: Option<PathBuf>,
    /// Dataset split when --episodes is not given.
    #[arg(long, default_value = "val_unseen")]
    pub split: String,
    /// Dataset directory when --episodes is not given.
    #[arg(long, default_value = "data/default")]
    pub data: PathBuf,
    /// Only the first N episodes.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Robots playing at once.
    #[arg(long, default_value_t = 1)]
    pub robots: usize,
    /// Send JPEG frames of this quality instead of lossless PNG.
    #[arg(long)]
    pub jpeg_quality: Option<u8>,
    /// Seconds a request may take.
    #[arg(long, default_value_t = 60.0)]
    pub timeout_s: f64,
    /// Output directory (records.jsonl).
    #[arg(long)]
    pub out: PathBuf,
}

/// The episodes of `--episodes`, or of the dataset split.
pub fn episodes(
    episodes: Option<&std::path::Path>,
    data: &std::path::Path,
    split: &str,
    limit: Option<usize>,
) -> anyhow::Result<Vec<adanav_sim::Episode>> {
    let path = episodes.map(|p| p.to_path_buf()).unwrap_or_else(|| {
        data.join("r2r")
            .join(split)
            .join(format!("{split}.json.gz"))
    });
    if !path.is_file() {
        bail!(
            "{} does not exist: generate the dataset with `adanav generate --out {}` or pass --episodes",
            path.display(),
            data.display()
        );
    }
    let mut eps = adanav_sim::read_episodes(&path)
        .with_context(|| format!("reading {}", path.display()))?
        .episodes;
    if let Some(n) = limit {
        eps.truncate(n);
    }
    Ok(eps)
}

/// The bearer token of `--api-key-env`.
pub fn token(var: Option<&str>) -> anyhow::Result<Option<String>> {
    var.map(|v| std::env::var(v).with_context(|| format!("--api-key-env: `{v}` is not set")))
        .transpose()
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let eps = episodes(
        args.episodes.as_deref(),
        &args.data,
        &args.split,
        args.limit,
    )?;
    let client = NavClient::new(
        &args.server,
        token(args.api_key_env.as_deref())?,
        Duration::from_secs_f64(args.timeout_s),
    );
    let info = client
        .info()
        .context("asking the server for its settings")?;
    let codec = match args.jpeg_quality {
        Some(q) if (1..=100).contains(&q) => FrameCodec::Jpeg(q),
        Some(q) => bail!("--jpeg-quality {q}: use 1..=100"),
        None => FrameCodec::Png,
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let path = args.out.join("records.jsonl");
    if path.exists() {
        bail!("{} exists: choose another --out", path.display());
    }
    let mut file =
        std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
    let n = eps.len();
    let run = run_sim_robots(
        &client,
        eps,
        sim_config(&info),
        args.robots,
        codec,
        |_, r| {
            use std::io::Write as _;
            let line = serde_json::to_string(r).unwrap_or_default();
            writeln!(file, "{line}").map_err(|e| adanav_serve::ServeError::Io {
                addr: path.display().to_string(),
                source: e,
            })
        },
    )
    .context("driving the simulated robots")?;
    println!(
        "{n} episodes on {} robots: {} env steps in {:.2} s ({:.0} steps/s), step latency p50 {:.2} ms, p99 {:.2} ms; records in {}",
        args.robots,
        run.env_steps,
        run.wall_s,
        run.env_steps as f64 / run.wall_s.max(1e-9),
        quantile(&run.latencies_ms, 0.5),
        quantile(&run.latencies_ms, 0.99),
        path.display()
    );
    Ok(())
}
