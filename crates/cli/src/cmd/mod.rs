//! Subcommands, one module each.

pub mod ablate;
pub mod bench_gemm;
pub mod bench_model;
pub mod bench_pretrain;
pub mod bench_serve;
pub mod bench_sim;
pub mod calibrate;
pub mod compare;
pub mod demo;
pub mod eval;
pub mod generate;
pub mod openai_args;
pub mod pretrain;
pub mod render;
pub mod robot;
pub mod score;
pub mod serve;
pub mod sim_robot;
pub mod train;
