//! Statistics of the embedded model's training trajectories: decisions per episode, share of
//! each action text, share of off-track error-correction texts, mean text lengths in words.
//!
//! `cargo run -p adanav-model --example trajectory_stats -- [EPISODES_FILE] [N] [SEED]`
//! (default: /tmp/ds/r2r/train/train.json.gz, the first 50 episodes, seed 0; also prints
//! the first perturbed trajectory's texts; generate a
//! dataset with `adanav generate --out /tmp/ds`).

use std::collections::BTreeMap;
use std::path::PathBuf;

use adanav_eval::ReasoningMode;
use adanav_sim::config::AgentConfig;
use adanav_sim::housegen::HouseConfig;
use adanav_vla::trajectory::{rollouts, RolloutSource, TrajectoryConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let path = PathBuf::from(
        args.next()
            .unwrap_or_else(|| "/tmp/ds/r2r/train/train.json.gz".into()),
    );
    let n: usize = args.next().map_or(Ok(50), |s| s.parse())?;
    let seed: u64 = args.next().map_or(Ok(0), |s| s.parse())?;
    let mut episodes = adanav_sim::read_episodes(&path)?.episodes;
    episodes.truncate(n);
    let source = RolloutSource::new(episodes, AgentConfig::default(), &HouseConfig::default())?;
    let indices: Vec<usize> = (0..source.episodes().len()).collect();
    let cfg = TrajectoryConfig::default();
    let start = std::time::Instant::now();
    let ts = rollouts(&source, &indices, &cfg, seed, None, &|_| {})?;
    let secs = start.elapsed().as_secs_f64();

    if let Some(t) = ts.iter().find(|t| t.noise > 0.0) {
        // One perturbed trajectory in full, to eyeball the texts.
        println!(
            "episode {} (noise {}): {}",
            t.episode_id, t.noise, t.instruction
        );
        for d in &t.decisions {
            println!(
                "  [{}] label `{}` executed `{}`\n    {}\n    {}\n    {}",
                d.pose_index,
                d.action_text,
                d.executed_text,
                d.oracle.description,
                d.oracle.summary,
                d.oracle.error_correction
            );
        }
    }
    let decisions: Vec<_> = ts.iter().flat_map(|t| &t.decisions).collect();
    let total = decisions.len().max(1) as f64;
    println!(
        "{} episodes, {} decisions ({:.1} per episode), {} poses, {:.2} s",
        ts.len(),
        decisions.len(),
        decisions.len() as f64 / ts.len().max(1) as f64,
        ts.iter().map(|t| t.poses.len()).sum::<usize>(),
        secs
    );
    let mut by_noise: BTreeMap<String, (usize, usize, usize)> = BTreeMap::new();
    for t in &ts {
        let e = by_noise.entry(format!("{:.1}", t.noise)).or_default();
        e.0 += 1;
        e.1 += t.success as usize;
        e.2 += t.decisions.len();
    }
    for (noise, (eps, ok, dec)) in &by_noise {
        println!(
            "noise {noise}: {eps} episodes, success {ok}/{eps}, {:.1} decisions per episode",
            *dec as f64 / *eps as f64
        );
    }
    let mut labels: BTreeMap<&str, usize> = BTreeMap::new();
    for d in &decisions {
        *labels.entry(&d.action_text).or_default() += 1;
    }
    println!("label shares:");
    for (text, c) in &labels {
        println!("  {:<24} {:5.1} %", text, 100.0 * *c as f64 / total);
    }
    let perturbed = decisions
        .iter()
        .filter(|d| d.executed_text != d.action_text)
        .count();
    let off = decisions
        .iter()
        .filter(|d| d.oracle.error_correction.starts_with("i am off track"))
        .count();
    println!(
        "executed != label: {:.1} %, off-track texts: {:.1} %",
        100.0 * perturbed as f64 / total,
        100.0 * off as f64 / total
    );
    println!("mean words per text:");
    for mode in ReasoningMode::ALL {
        let words: usize = decisions
            .iter()
            .map(|d| d.oracle.get(mode).split(' ').count())
            .sum();
        println!("  {:<17} {:.1}", mode.name(), words as f64 / total);
    }
    let iw: usize = ts.iter().map(|t| t.instruction.split(' ').count()).sum();
    println!(
        "  instruction       {:.1}",
        iw as f64 / ts.len().max(1) as f64
    );
    Ok(())
}
