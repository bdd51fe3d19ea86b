//! `adanav bench-gemm`: what the machine can do in f32 matrix products at the embedded
//! model's shapes, the yardstick for the agent loop's FLOP rate (`adanav bench-model`
//! reports the FLOPs of every call). Two kernels: the engine's own
//! ([`adanav_vla::gemm::matmul`], which the agent loop runs) and candle's
//! (the `gemm` crate, which pretraining runs), each on one core and on every core at once
//! (one independent product per thread, the way slot threads use the cores). A large
//! square product gives the practical peak the shapes are compared with.

use std::time::Instant;

use anyhow::Context;
use serde::Serialize;

/// Arguments of `adanav bench-gemm`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Seconds per measurement.
    #[arg(long, default_value_t = 0.5)]
    pub seconds: f64,
    /// Threads of the "all cores" measurements (default: the machine's parallelism).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Write the results as JSON here.
    #[arg(long)]
    pub json: Option<std::path::PathBuf>,
}

/// One shape's rates, GFLOP/s.
#[derive(Debug, Serialize)]
struct Row {
    what: String,
    m: usize,
    k: usize,
    n: usize,
    engine_1: f64,
    engine_all: f64,
    candle_1: f64,
    candle_all: f64,
}

fn data(len: usize, seed: u32) -> Vec<f32> {
    (0..len)
        .map(|i| ((i as u32).wrapping_mul(2654435761).wrapping_add(seed) % 1000) as f32 / 1e3)
        .collect()
}

/// GFLOP/s of `f` (one product of `flops`) repeated for about `seconds` on each of
/// `threads` threads at once (the sum over threads).
fn rate(threads: usize, seconds: f64, flops: f64, f: &(dyn Fn() + Sync)) -> f64 {
    let per_thread = |_: usize| -> f64 {
        f(); // warm-up
        let t0 = Instant::now();
        let mut n = 0u64;
        while t0.elapsed().as_secs_f64() < seconds {
            f();
            n += 1;
        }
        n as f64 * flops / t0.elapsed().as_secs_f64() / 1e9
    };
    if threads <= 1 {
        return per_thread(0);
    }
    std::thread::scope(|s| {
        let hs: Vec<_> = (0..threads)
            .map(|i| s.spawn(move || per_thread(i)))
            .collect();
        hs.into_iter().map(|h| h.join().unwrap_or(0.0)).sum()
    })
}

/// The rates of one `[m, k] x [k, n]` product.
fn measure(what: &str, m: usize, k: usize, n: usize, args: &Args, threads: usize) -> Row {
    let x = data(m * k, 1);
    let wt = data(k * n, 2);
    let flops = 2.0 * (m * k * n) as f64;
    let engine = || {
        let mut out = vec![0f32; m * n];
        adanav_vla::gemm::matmul(&x, m, k, &wt, n, &mut out);
        std::hint::black_box(&out);
    };
    let dev = candle_core::Device::Cpu;
    let (cx, cw) = match (
        candle_core::Tensor::from_vec(x.clone(), (m, k), &dev),
        candle_core::Tensor::from_vec(wt.clone(), (k, n), &dev),
    ) {
        (Ok(a), Ok(b)) => (a, b),
        _ => unreachable!("shapes match the data"),
    };
    let candle = || {
        let _ = std::hint::black_box(cx.matmul(&cw));
    };
    Row {
        what: what.to_string(),
        m,
        k,
        n,
        engine_1: rate(1, args.seconds, flops, &engine),
        engine_all: rate(threads, args.seconds, flops, &engine),
        candle_1: rate(1, args.seconds, flops, &candle),
        candle_all: rate(threads, args.seconds, flops, &candle),
    }
}

/// One core's practical peak, GFLOP/s: the engine kernel on a 384 x 384 x 384 product.
pub fn peak_gflops(seconds: f64) -> f64 {
    let n = 384;
    let (x, wt) = (data(n * n, 1), data(n * n, 2));
    rate(1, seconds, 2.0 * (n * n * n) as f64, &|| {
        let mut out = vec![0f32; n * n];
        adanav_vla::gemm::matmul(&x, n, n, &wt, n, &mut out);
        std::hint::black_box(&out);
    })
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.seconds > 0.0 && args.seconds.is_finite()) {
        anyhow::bail!("--seconds must be a positive number (got {})", args.seconds);
    }
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    // candle's products stay on one thread each, as at inference.
    adanav_vla::configure_inference_threads();
    // d = 96 with 3 heads and a 4x MLP, the committed checkpoints' shapes: a 41-row prompt
    // suffix (an action call's rows after its cached prefix), 8 slots' suffixes batched,
    // and a decoding step of 8 slots.
    let shapes: [(&str, usize, usize, usize); 10] = [
        ("qkv, one prompt", 41, 96, 288),
        ("mlp.fc, one prompt", 41, 96, 384),
        ("mlp.proj, one prompt", 41, 384, 96),
        ("qkv, 8 prompts", 328, 96, 288),
        ("mlp.fc, 8 prompts", 328, 96, 384),
        ("mlp.proj, 8 prompts", 328, 384, 96),
        ("qkv, decode 1 slot", 1, 96, 288),
        ("qkv, decode 8 slots", 8, 96, 288),
        ("mlp.fc, decode 8 slots", 8, 96, 384),
        ("peak: 384 cube", 384, 384, 384),
    ];
    println!(
        "f32 matrix products, GFLOP/s (1 thread | {threads} threads at once, summed); {} s each",
        args.seconds
    );
    println!(
        "{:<24} {:>5} {:>4} {:>4} | {:>10} {:>10} | {:>10} {:>10}",
        "shape", "m", "k", "n", "engine 1", "engine all", "candle 1", "candle all"
    );
    let mut rows = Vec::new();
    for (what, m, k, n) in shapes {
        let r = measure(what, m, k, n, &args, threads);
        println!(
            "{:<24} {:>5} {:>4} {:>4} | {:>10.1} {:>10.1} | {:>10.1} {:>10.1}",
            r.what, r.m, r.k, r.n, r.engine_1, r.engine_all, r.candle_1, r.candle_all
        );
        rows.push(r);
    }
    if let Some(p) = &args.json {
        adanav_sim::write_atomic(p, serde_json::to_string_pretty(&rows)?.as_bytes())
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
