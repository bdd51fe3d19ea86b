//! `adanav`: the command-line tool. One module per subcommand under `cmd/`, each with an
//! `Args` (clap derive) and a `run(args) -> anyhow::Result<()>`.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// candle allocates a fresh buffer for every tensor op; glibc's malloc spent 12 % of an
/// `adanav eval` profile in its bins once continuous batching interleaved the lifetimes of
/// many episodes' tensors (BENCHMARKS.md, 2026-12-17).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

mod cmd;
mod default_model;
mod flags;
mod lock;
mod pairing;
mod study;

/// AdaNav: uncertainty-adaptive reasoning for vision-language navigation (VLN-CE).
#[derive(Parser)]
#[command(name = "adanav", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate a dataset of procedural houses and R2R-CE / RxR-CE episodes.
    Generate(cmd::generate::Args),
    /// Render the egocentric frames along an episode's reference path and its top-down map.
    Render(cmd::render::Args),
    /// The benchmarks: `adanav bench sim|model|gemm|pretrain|serve` (results in
    /// BENCHMARKS.md).
    Bench {
        #[command(subcommand)]
        which: Bench,
    },
    /// `adanav bench sim` (the earlier name).
    #[command(hide = true)]
    BenchSim(cmd::bench_sim::Args),
    /// `adanav bench model` (the earlier name).
    #[command(hide = true)]
    BenchModel(cmd::bench_model::Args),
    /// `adanav bench gemm` (the earlier name).
    #[command(hide = true)]
    BenchGemm(cmd::bench_gemm::Args),
    /// `adanav bench pretrain` (the earlier name).
    #[command(hide = true)]
    BenchPretrain(cmd::bench_pretrain::Args),
    /// Score trajectories (VLN-CE r2r inference format) with the VLN-CE metrics.
    Score(cmd::score::Args),
    /// Evaluate the agent loop with a base model (the embedded VLA or an OpenAI-compatible
    /// server) on an episodes file.
    Eval(cmd::eval::Args),
    /// Estimate the prior's tau0 from a run without reasoning (writes calibration.json).
    Calibrate(cmd::calibrate::Args),
    /// Paired statistics of runs on the same episodes (intervals, McNemar, sign test).
    Compare(cmd::compare::Args),
    /// Train the UAR block with Heuristic-to-RL (resumable).
    Train(cmd::train::Args),
    /// Pretrain the embedded VLA by behaviour cloning on expert trajectories (resumable).
    Pretrain(cmd::pretrain::Args),
    /// Run the AdaNav study (calibrate, train, seven variants) and write the report (resumable).
    Demo(cmd::demo::Args),
    /// Run the paper's ablations on top of the main study and add them to its report.
    Ablate(cmd::ablate::Args),
    /// Serve AdaNav to robots over HTTP / WebSocket (native API, StreamVLN's /eval_vln).
    Serve(cmd::serve::Args),
    /// Drive a robot running rosbridge_server with a navigation server.
    Robot(cmd::robot::Args),
    /// Play simulator episodes against a server, one or many robots at once.
    SimRobot(cmd::sim_robot::Args),
    /// `adanav bench serve` (the earlier name).
    #[command(hide = true)]
    BenchServe(cmd::bench_serve::Args),
}

/// The benchmarks.
// Parsed once per process: the size of the largest flag set does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Bench {
    /// The simulator (step + render throughput, geodesic field, generation).
    Sim(cmd::bench_sim::Args),
    /// The embedded model in the agent loop (decision latency, env steps/s).
    Model(cmd::bench_model::Args),
    /// f32 matrix products at the embedded model's shapes (GFLOP/s, the peak).
    Gemm(cmd::bench_gemm::Args),
    /// Pretraining on a phase config (examples/s, time per stage of a batch).
    Pretrain(cmd::bench_pretrain::Args),
    /// The server with 1, 10 and 100 simulated robots against in-process eval.
    Serve(cmd::bench_serve::Args),
}

fn main() -> ExitCode {
    let command = Cli::parse().command;
    if matches!(
        command,
        Command::Eval(_)
            | Command::Train(_)
            | Command::Calibrate(_)
            | Command::Demo(_)
            | Command::Ablate(_)
            | Command::Serve(_)
            | Command::Robot(_)
            | Command::Bench {
                which: Bench::Model(_) | Bench::Serve(_)
            }
            | Command::BenchModel(_)
            | Command::BenchServe(_)
    ) {
        adanav_vla::configure_inference_threads();
    }
    let result = match command {
        Command::Generate(a) => cmd::generate::run(a),
        Command::Render(a) => cmd::render::run(a),
        // The earlier top-level names run the same benchmarks.
        Command::Bench {
            which: Bench::Sim(a),
        }
        | Command::BenchSim(a) => cmd::bench_sim::run(a),
        Command::Bench {
            which: Bench::Model(a),
        }
        | Command::BenchModel(a) => cmd::bench_model::run(a),
        Command::Bench {
            which: Bench::Gemm(a),
        }
        | Command::BenchGemm(a) => cmd::bench_gemm::run(a),
        Command::Bench {
            which: Bench::Pretrain(a),
        }
        | Command::BenchPretrain(a) => cmd::bench_pretrain::run(a),
        Command::Bench {
            which: Bench::Serve(a),
        }
        | Command::BenchServe(a) => cmd::bench_serve::run(a),
        Command::Score(a) => cmd::score::run(a),
        Command::Eval(a) => cmd::eval::run(a),
        Command::Calibrate(a) => cmd::calibrate::run(a),
        Command::Compare(a) => cmd::compare::run(a),
        Command::Train(a) => cmd::train::run(a),
        Command::Pretrain(a) => cmd::pretrain::run(a),
        Command::Demo(a) => cmd::demo::run(a),
        Command::Ablate(a) => cmd::ablate::run(a),
        Command::Serve(a) => cmd::serve::run(a),
        Command::Robot(a) => cmd::robot::run(a),
        Command::SimRobot(a) => cmd::sim_robot::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // The context chain, without causes whose text a message above already includes
            // (library errors print their source in their own message).
            let mut msg = e.to_string();
            for cause in e.chain().skip(1) {
                let c = cause.to_string();
                if !msg.contains(&c) {
                    msg.push_str(": ");
                    msg.push_str(&c);
                }
            }
            eprintln!("error: {msg}");
            ExitCode::from(2)
        }
    }
}

#[cfg(test)]
mod cli_definition {
    /// Clap's own consistency checks over every subcommand (two flags with one name, e.g.
    /// flattened flag groups, would otherwise panic only when that subcommand is used).
    #[test]
    fn every_subcommand_definition_is_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}

#[cfg(test)]
mod committed_configs;
