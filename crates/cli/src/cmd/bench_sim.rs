//! `adanav bench-sim`: simulator throughput, printed as a table and optionally written as
//! JSON. Measures RGB render frames/s (one core and all cores, each rayon thread with its
//! own buffer), env step + render steps/s, geodesic field build and query cost, on houses
//! generated from consecutive seeds. The target: at least 10,000 frames/s at
//! 128 x 128 on one core (habitat-sim publishes 4,093 frames/s for one GPU process).
//!
//! Dataset generation time is measured by timing `adanav generate` itself (see
//! BENCHMARKS.md); this command does not repeat it.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use rayon::prelude::*;
use serde::Serialize;

use adanav_sim::collision::Collider;
use adanav_sim::config::AgentConfig;
use adanav_sim::env::Env;
use adanav_sim::geodesic::GeodesicField;
use adanav_sim::housegen::{generate_house, HouseConfig};
use adanav_sim::render::{Camera, Renderer};
use adanav_sim::{Action, House, Pose};

/// Arguments of `adanav bench-sim`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Seed of the first house; houses use consecutive seeds.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Number of generated houses to spread the work over.
    #[arg(long, default_value_t = 4)]
    pub houses: usize,
    /// Frames (or steps) per measurement.
    #[arg(long, default_value_t = 40_000)]
    pub frames: usize,
    /// Square image sizes to render, pixels.
    #[arg(long, value_delimiter = ',', default_values_t = vec![128u32, 224])]
    pub sizes: Vec<u32>,
    /// Threads for the all-cores rows (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Geodesic fields to build (random goals).
    #[arg(long, default_value_t = 8)]
    pub fields: usize,
    /// Write the results as JSON to this file too.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// One measured row.
#[derive(Debug, Serialize)]
struct Row {
    what: String,
    threads: usize,
    count: usize,
    seconds: f64,
    per_second: f64,
    unit: &'static str,
}

/// SplitMix64: a tiny deterministic generator for benchmark poses.
struct Mix(u64);

impl Mix {
    fn next(&mut self) -> u64 {
        let out = adanav_sim::hash::splitmix64(self.0);
        self.0 = self.0.wrapping_add(adanav_sim::hash::GOLDEN);
        out
    }

    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// `n` free poses (agent disc fits) with random headings in `house`.
fn free_poses(house: &House, collider: &Collider, n: usize, rng: &mut Mix) -> Vec<Pose> {
    let b = house.bounds;
    let mut out = Vec::with_capacity(n);
    let mut tries = 0usize;
    while out.len() < n && tries < n * 1000 {
        tries += 1;
        let x = b.min[0] + rng.unit() * (b.max[0] - b.min[0]);
        let z = b.min[1] + rng.unit() * (b.max[1] - b.min[1]);
        if collider.is_free([x, z]) {
            out.push(Pose {
                position: [x, 0.0, z],
                heading: (rng.unit() * 2.0 - 1.0) * std::f64::consts::PI,
            });
        }
    }
    out
}

struct Scene {
    house: Arc<House>,
    renderer: Renderer,
    collider: Arc<Collider>,
    poses: Vec<Pose>,
}

fn time<F: FnOnce() -> usize>(f: F) -> (usize, f64) {
    let t = Instant::now();
    let n = f();
    (n, t.elapsed().as_secs_f64())
}

fn row(what: String, threads: usize, (count, seconds): (usize, f64), unit: &'static str) -> Row {
    Row {
        what,
        threads,
        count,
        seconds,
        per_second: count as f64 / seconds.max(1e-12),
        unit,
    }
}

/// Render `frames` frames cycling over the scenes' poses, on the current thread pool.
fn render_frames(scenes: &[Scene], cam: &Camera, frames: usize, parallel: bool) -> usize {
    let n = cam.pixels() * 3;
    let one = |buf: &mut Vec<u8>, i: usize| {
        let s = &scenes[i % scenes.len()];
        let p = &s.poses[(i / scenes.len()) % s.poses.len()];
        // Sizes are validated up front, so this cannot fail.
        let _ = s.renderer.render_rgb(p, cam, buf);
    };
    if parallel {
        (0..frames)
            .into_par_iter()
            .for_each_init(|| vec![0u8; n], one);
    } else {
        let mut buf = vec![0u8; n];
        (0..frames).for_each(|i| one(&mut buf, i));
    }
    frames
}

/// Step `steps` random actions (60 % forward, 20 % each turn; restart on episode end) and
/// render after each, over one env per scene (per thread when `parallel`).
fn step_and_render(scenes: &[Scene], cam: &Camera, steps: usize, parallel: bool) -> usize {
    let n = cam.pixels() * 3;
    let run = |chunk: usize, count: usize| {
        let mut buf = vec![0u8; n];
        let mut rng = Mix(chunk as u64);
        let s = &scenes[chunk % scenes.len()];
        let cfg = AgentConfig::default();
        let start = s.poses[chunk % s.poses.len()];
        let make = || Env::with_collider(s.house.clone(), s.collider.clone(), cfg, start);
        let Ok(mut env) = make() else { return 0 };
        for _ in 0..count {
            let a = match rng.next() % 5 {
                0 => Action::TurnLeft,
                1 => Action::TurnRight,
                _ => Action::MoveForward,
            };
            match env.step(a) {
                Ok(o) if !o.done => {}
                _ => match make() {
                    Ok(e) => env = e,
                    Err(_) => return 0,
                },
            }
            let _ = s.renderer.render_rgb(&env.pose(), cam, &mut buf);
        }
        count
    };
    let chunks = 64.min(steps.max(1));
    let per = steps / chunks;
    if parallel {
        (0..chunks).into_par_iter().map(|c| run(c, per)).sum()
    } else {
        (0..chunks).map(|c| run(c, per)).sum()
    }
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.houses > 0, "--houses must be at least 1");
    let threads = args.threads.unwrap_or_else(num_cpus);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("building the thread pool")?;
    let hcfg = HouseConfig::default();
    let agent = AgentConfig::default();
    let mut rng = Mix(args.seed);
    let (scenes, gen_s): (Vec<Scene>, f64) = {
        let t = Instant::now();
        let scenes = (0..args.houses as u64)
            .map(|k| {
                let house = Arc::new(generate_house(args.seed + k, &hcfg));
                let collider = Arc::new(Collider::new(&house, agent.radius));
                let poses = free_poses(&house, &collider, 256, &mut rng);
                let renderer = Renderer::new(&house);
                Scene {
                    house,
                    renderer,
                    collider,
                    poses,
                }
            })
            .collect::<Vec<_>>();
        (scenes, t.elapsed().as_secs_f64())
    };
    anyhow::ensure!(
        scenes.iter().all(|s| !s.poses.is_empty()),
        "a generated house has no free position for the agent (seed {})",
        args.seed
    );
    let mut rows = vec![row(
        "generate house + collider + renderer".into(),
        1,
        (args.houses, gen_s),
        "houses/s",
    )];
    for &size in &args.sizes {
        let cam = Camera::with_size(size, size);
        cam.validate()?;
        let what = format!("render rgb {size}x{size}");
        rows.push(row(
            what.clone(),
            1,
            time(|| render_frames(&scenes, &cam, args.frames, false)),
            "frames/s",
        ));
        let all = pool.install(|| time(|| render_frames(&scenes, &cam, args.frames, true)));
        rows.push(row(what, threads, all, "frames/s"));
        let what = format!("env step + render {size}x{size}");
        rows.push(row(
            what.clone(),
            1,
            time(|| step_and_render(&scenes, &cam, args.frames, false)),
            "steps/s",
        ));
        let all = pool.install(|| time(|| step_and_render(&scenes, &cam, args.frames, true)));
        rows.push(row(what, threads, all, "steps/s"));
    }
    // Geodesic fields: build for random goals, then query random positions.
    let mut fields = Vec::new();
    let build = time(|| {
        for k in 0..args.fields {
            let s = &scenes[k % scenes.len()];
            let g = s.poses[(k * 7) % s.poses.len()].position;
            fields.push((
                k % scenes.len(),
                GeodesicField::new(&s.house, g, agent.radius),
            ));
        }
        args.fields
    });
    rows.push(row("geodesic field build".into(), 1, build, "fields/s"));
    let queries = args.frames * 10;
    let mut sink = 0.0;
    let query = time(|| {
        for i in 0..queries {
            let (si, f) = &fields[i % fields.len().max(1)];
            let s = &scenes[*si];
            let d = f.distance(s.poses[i % s.poses.len()].position);
            if d.is_finite() {
                sink += d;
            }
        }
        queries
    });
    rows.push(row("geodesic distance query".into(), 1, query, "queries/s"));
    std::hint::black_box(sink);

    println!(
        "{:<40} {:>7} {:>9} {:>9} {:>14}",
        "measure", "threads", "count", "seconds", "rate"
    );
    for r in &rows {
        println!(
            "{:<40} {:>7} {:>9} {:>9.3} {:>12.0} {}",
            r.what, r.threads, r.count, r.seconds, r.per_second, r.unit
        );
    }
    if let Some(path) = &args.json {
        let json = serde_json::json!({
            "seed": args.seed,
            "houses": args.houses,
            "threads": threads,
            "rows": rows,
        });
        let bytes = serde_json::to_vec_pretty(&json)?;
        adanav_sim::write_atomic(path, &bytes)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn num_cpus() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}
