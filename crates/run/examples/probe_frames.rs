//! Diagnostic: how much a checkpoint's first action token depends on the frame it sees.
//!
//! For the first decisions of the first train episodes it prints P(move), P(turn),
//! P(stop) of the first action token with the decision's own frame and with a frame of
//! another decision (same instruction, no memory, no history), then the mean change of
//! P(turn) and the mean P(turn) where the expert turns vs where it moves. A model whose
//! actions ignore vision shows a change near 0.
//!
//! `cargo run --release -p adanav-model --example probe_frames -- <checkpoint> [episodes.json.gz]`

use std::error::Error;
use std::path::PathBuf;

use adanav_model::sim_env::RgbFrame;
use adanav_vla::checkpoint::load_checkpoint;
use adanav_vla::pretrain::{build_trajectories, PretrainConfig};
use adanav_vla::prompt::{build_prompt, FrameRef, Memory, Task};

fn softmax(l: &[f32]) -> Vec<f32> {
    let m = l.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f32> = l.iter().map(|x| (x - m).exp()).collect();
    let s: f32 = e.iter().sum();
    e.iter().map(|x| x / s).collect()
}

fn main() -> Result<(), Box<dyn Error>> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(
        args.next()
            .ok_or("usage: probe_frames <checkpoint> [episodes]")?,
    );
    let mut cfg = PretrainConfig {
        max_episodes: Some(12),
        ..PretrainConfig::default()
    };
    if let Some(e) = args.next() {
        cfg.episodes = PathBuf::from(e);
    }
    let net = load_checkpoint(&dir)?;
    let (source, trajs) = build_trajectories(&cfg, &|_| {})?;
    let cam = net.vla.config().camera();
    let special = *net.tokenizer.special();
    let first_id = |w: &str| -> Result<usize, Box<dyn Error>> {
        Ok(*net.tokenizer.encode(w)?.first().ok_or("empty token")? as usize)
    };
    let (mv, tu, st) = (first_id("move")?, first_id("turn")?, first_id("stop")?);
    let (mut frames, mut items) = (Vec::new(), Vec::new());
    for t in &trajs {
        let renderer = source.renderer(t.episode_index)?;
        let instr = net.tokenizer.encode(&t.instruction)?;
        for d in t.decisions.iter().take(10) {
            let mut rgb = vec![0u8; cam.pixels() * 3];
            renderer.render_rgb(&t.poses[d.pose_index], &cam, &mut rgb)?;
            frames.push(RgbFrame {
                width: cam.width,
                height: cam.height,
                rgb,
            });
            items.push((instr.clone(), d.pose_index, d.action_text.clone()));
        }
    }
    let refs: Vec<&RgbFrame> = frames.iter().collect();
    let px = net.vla.vision().pixels(&refs, net.vla.device())?;
    let ft = net.vla.vision().forward(&px)?;
    let first = |instr: &[u32], frame: usize, step: usize| -> Result<[f32; 3], Box<dyn Error>> {
        let prompt = build_prompt(
            &special,
            instr,
            &Memory::default(),
            &[],
            &[],
            FrameRef { frame, step },
            Task::Act,
        );
        let (_, logits) = net
            .vla
            .generate(&prompt, Some(&ft), special.eos, 1, &mut |_| special.eos)?;
        let p = softmax(logits.first().ok_or("no logits")?);
        Ok([p[mv], p[tu], p[st]])
    };
    let n = items.len();
    let (mut change, mut turn_t, mut turn_m, mut nt, mut nm) = (0f32, 0f32, 0f32, 0, 0);
    for (k, (instr, step, text)) in items.iter().enumerate() {
        let own = first(instr, k, *step)?;
        let other = first(instr, (k + n / 2) % n, *step)?;
        change += (own[1] - other[1]).abs();
        if text.starts_with("turn") {
            turn_t += own[1];
            nt += 1;
        } else if text.starts_with("move") {
            turn_m += own[1];
            nm += 1;
        }
        if k < 20 {
            println!(
                "{text:<24} P(move, turn, stop) own frame {:.2} {:.2} {:.2} | other frame {:.2} {:.2} {:.2}",
                own[0], own[1], own[2], other[0], other[1], other[2]
            );
        }
    }
    println!(
        "decisions {n}: mean |change of P(turn)| with another frame {:.3}",
        change / n.max(1) as f32
    );
    println!(
        "mean P(turn) where the expert turns {:.3} ({nt}), where it moves {:.3} ({nm})",
        turn_t / nt.max(1) as f32,
        turn_m / nm.max(1) as f32
    );
    Ok(())
}
