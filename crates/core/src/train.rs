//! Heuristic-to-RL training of the UAR block (AdaNav Algorithm 1), one iteration at a time:
//!
//! 1. **rollout**: for each training episode of the iteration, G rollouts in one lock-step
//!    batch, modes sampled from `p_final = lambda p_prior + (1 - lambda) pi_sel` (Eq. 9),
//!    lambda from the schedule (1 -> 0);
//! 2. **returns**: `R = sum_t beta^(t-1) (r_t - w c_rea(t))` per rollout (Eq. 10-12);
//! 3. **group advantages**: returns normalised within each episode's group;
//! 4. **loss**: `pg_loss = -(1/#rollouts) sum_g A_g sum_t ln p_final(m_t)`; the gradient
//!    reaches W1, W2, W3, b through `(1 - lambda) pi_sel`; with `entropy_coef` > 0 (not the
//!    paper's) minus `entropy_coef (1/#rollouts) sum_g sum_t H(pi_sel)`;
//! 5. **step**: AdamW;
//! 6. **log**: one JSON line per iteration, same keys every time (`train_log.jsonl`);
//! 7. **checkpoint**: atomic, every `checkpoint_every` iterations and at the end of a call.
//!
//! Episode order: the episodes are shuffled once per epoch with an RNG from (seed, epoch);
//! the g-th rollout of the j-th episode visit has rollout index `j G + g`. Nothing else is
//! random, so a resumed run reproduces an uninterrupted one bit for bit. Fine-tuning the
//! base model ([`crate::NavModel::trainable_parameters`]) is not implemented yet: it needs
//! differentiable action log-probabilities from the model.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use candle_core::{Device, Tensor};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::adamw::{AdamW, AdamWParams};
use crate::agent::{Agent, Rollout};
use crate::checkpoint::{check_same_config, load_checkpoint, save_checkpoint};
use crate::config::TrainConfig;
use crate::env::EnvSource;
use crate::error::{CoreError, Result};
use crate::history::EntropyHistory;
use crate::io::{ensure_parent, write_atomic, write_json};
use crate::mode::ModeSet;
use crate::model::NavModel;
use crate::reward::{group_advantages, group_returns};
use crate::schedule::{entropy, lambda_at};
use crate::trigger::Trigger;
use crate::uar::{UarBlock, UarDims, UarInput};

/// Name of the per-iteration log inside a run directory.
pub const TRAIN_LOG_FILE: &str = "train_log.jsonl";

/// One line of the training log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationLog {
    /// Iteration index (0-based).
    pub iteration: usize,
    /// lambda of this iteration.
    pub lambda: f64,
    /// Mean return over the iteration's rollouts.
    pub mean_return: f64,
    /// Fraction of rollouts that succeeded.
    pub success_rate: f64,
    /// Reasoning calls per rollout, by enabled mode (every mode always present).
    pub reasoning_calls_per_episode: BTreeMap<String, f64>,
    /// Reasoning tokens per rollout.
    pub reasoning_tokens_per_episode: f64,
    /// Mean entropy of p_final over the iteration's decisions, nats.
    pub mean_p_final_entropy: f64,
    /// The policy-gradient loss before the step.
    pub pg_loss: f64,
    /// Decisions that entered the loss.
    pub decisions: usize,
    /// Wall time of the iteration, milliseconds.
    pub wall_ms: f64,
}

/// How a call to [`train`] runs.
#[derive(Debug, Clone, Copy, Default)]
pub struct TrainOptions<'a> {
    /// Run directory for config, log and checkpoints (`None`: nothing is written).
    pub run_dir: Option<&'a Path>,
    /// Continue from the run directory's checkpoint.
    pub resume: bool,
    /// Stop after this many iterations in this call (an interruption, for tests and
    /// time-boxed jobs); `None` runs to `iterations`.
    pub max_iterations_this_call: Option<usize>,
}

/// What a call to [`train`] returns.
#[derive(Debug)]
pub struct TrainOutcome {
    /// The trained UAR block.
    pub uar: UarBlock,
    /// Iterations completed in total (including those before a resume).
    pub iterations_done: usize,
    /// Log lines of this call.
    pub logs: Vec<IterationLog>,
}

/// Runs Heuristic-to-RL training of the UAR block on `model` over `episodes`.
pub fn train<M, S>(
    model: &mut M,
    episodes: &S,
    cfg: &TrainConfig,
    opts: TrainOptions<'_>,
) -> Result<TrainOutcome>
where
    M: NavModel,
    S: EnvSource,
    S::Env: crate::env::NavEnv<Obs = M::Obs>,
{
    let dims = model.feature_dims();
    train_with(dims, episodes.len(), cfg, opts, |agent, jobs| {
        let envs = jobs
            .iter()
            .map(|&(index, rollout)| Ok((episodes.make(index)?, rollout)))
            .collect::<Result<Vec<_>>>()?;
        agent.run_batch(model, envs)
    })
}

/// The agent of a training rollout at `lambda` (modes sampled from p_final), as every
/// rollout of [`train`] uses it; public so that rollouts run elsewhere (other processes,
/// [`train_with`]) are the same.
pub fn training_agent<'a>(
    cfg: &TrainConfig,
    modes: &'a ModeSet,
    uar: &'a UarBlock,
    lambda: f64,
) -> Agent<'a> {
    Agent {
        modes,
        uar: Some(uar),
        trigger: Trigger::training(cfg.trigger, lambda),
        prior: cfg.prior,
        cfg: cfg.agent,
        success_distance: cfg.reward.success_distance,
        seed: cfg.seed,
    }
}

/// [`train`] with the rollouts of each iteration done by `rollout(agent, jobs)`: `jobs`
/// are (episode index in 0..`num_episodes`, rollout index) pairs, G consecutive ones per
/// episode, and the rollouts must come back in that order. `agent` is the iteration's
/// [`training_agent`]; a distributed caller ships its UAR weights and lambda to workers
/// that rebuild it, run their share with `Agent::run_batch` and return the rollouts. Every
/// rollout's randomness comes from its own seed, so the trained block does not depend on
/// how the jobs were split.
pub fn train_with(
    feature_dims: crate::model::FeatureDims,
    num_episodes: usize,
    cfg: &TrainConfig,
    opts: TrainOptions<'_>,
    mut rollout: impl FnMut(&Agent<'_>, &[(usize, u64)]) -> Result<Vec<Rollout>>,
) -> Result<TrainOutcome> {
    // ==== setup: modes, UAR block, optimizer (or the checkpoint's) ====
    cfg.validate()?;
    if num_episodes == 0 {
        return Err(CoreError::config("train.episodes", "no training episodes"));
    }
    let modes = ModeSet::from_kind(&cfg.modes)?;
    let dims = UarDims {
        history: EntropyHistory::feature_len(modes.num_outputs()),
        obs: feature_dims.obs,
        instr: feature_dims.instr,
        outputs: modes.num_outputs(),
    };
    let adam = AdamWParams {
        lr: cfg.lr,
        beta1: cfg.adam_beta1,
        beta2: cfg.adam_beta2,
        eps: cfg.adam_eps,
        weight_decay: cfg.weight_decay,
    };
    let make_opt = |uar: &UarBlock| AdamW::new(uar.vars(), adam);
    let restored = match (opts.resume, opts.run_dir) {
        (true, Some(dir)) => load_checkpoint(dir, make_opt)?,
        (true, None) => return Err(CoreError::config("train.resume", "needs a run directory")),
        (false, _) => None,
    };
    let (uar, mut opt, start) = match restored {
        Some(r) => {
            if let Some(dir) = opts.run_dir {
                check_same_config(dir, &r.meta.config, cfg)?;
            }
            (r.uar, r.opt, r.meta.iterations_done)
        }
        None => {
            let uar = UarBlock::new(dims, cfg.uar.init_std, cfg.seed)?;
            let opt = make_opt(&uar)?;
            (uar, opt, 0)
        }
    };
    if let Some(dir) = opts.run_dir {
        write_json(&dir.join("config.json"), cfg)?;
        truncate_log(&dir.join(TRAIN_LOG_FILE), start)?;
    }
    let end = match opts.max_iterations_this_call {
        Some(k) => (start + k).min(cfg.iterations),
        None => cfg.iterations,
    };
    let group = cfg.group_size;
    let mut logs = Vec::new();

    for iteration in start..end {
        let t0 = Instant::now();
        // ==== ALGO: lambda of this iteration (Eq. 9 schedule) ====
        let lambda = lambda_at(&cfg.schedule, iteration, cfg.iterations);
        let agent = training_agent(cfg, &modes, &uar, lambda);

        // ==== ROLLOUT: G rollouts per episode, all in one lock-step batch ====
        let mut jobs = Vec::with_capacity(cfg.episodes_per_iteration * group);
        for e in 0..cfg.episodes_per_iteration {
            let visit = iteration * cfg.episodes_per_iteration + e;
            let index = episode_at(visit, num_episodes, cfg.seed);
            for g in 0..group {
                jobs.push((index, (visit * group + g) as u64));
            }
        }
        let rollouts: Vec<Rollout> = rollout(&agent, &jobs)?;
        if rollouts.len() != jobs.len() {
            return Err(CoreError::config(
                "train.rollouts",
                format!(
                    "{} rollouts came back for {} jobs",
                    rollouts.len(),
                    jobs.len()
                ),
            ));
        }

        // ==== RETURNS (Eq. 10-12) and GROUP ADVANTAGES, one group per episode ====
        let mut batch_returns = Vec::with_capacity(rollouts.len());
        let mut batch_advantages = Vec::with_capacity(rollouts.len());
        for chunk in rollouts.chunks(group) {
            let outcomes: Vec<_> = chunk.iter().map(|r| r.outcome.clone()).collect();
            let returns = group_returns(&outcomes, &cfg.reward);
            batch_advantages.extend(group_advantages(&returns, cfg.reward.advantage_eps));
            batch_returns.extend(returns);
        }

        // ==== LOSS: pg_loss = -(1/#rollouts) sum_g A_g sum_t ln p_final(m_t) ====
        let mut b_inputs = Vec::new();
        let (mut b_onehot, mut b_prior, mut b_lambda, mut b_weight) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let n_out = dims.outputs;
        for (r, adv) in rollouts.iter().zip(&batch_advantages) {
            for s in &r.samples {
                b_inputs.push(UarInput {
                    history: &s.history,
                    obs: &s.obs,
                    instr: &s.instr,
                });
                b_onehot.extend((0..n_out).map(|k| if k == s.index { 1f32 } else { 0.0 }));
                b_prior.push(s.prior[s.index] as f32);
                b_lambda.push(s.lambda as f32);
                b_weight.push((adv / rollouts.len() as f64) as f32);
            }
        }
        let n = b_inputs.len();
        let pg_loss_value;
        if n > 0 {
            let dev = Device::Cpu;
            let pi_sel = uar.pi_sel(&uar.batch(&b_inputs)?)?; // [n, |M|+1]
            let onehot = Tensor::from_vec(b_onehot, (n, n_out), &dev)?;
            let pi_chosen = (&pi_sel * onehot)?.sum(1)?; // [n]
            let lam = Tensor::from_vec(b_lambda, n, &dev)?;
            let prior_part = (Tensor::from_vec(b_prior, n, &dev)? * &lam)?;
            let learned_part = (pi_chosen * lam.affine(-1.0, 1.0)?)?;
            let log_p_final = (prior_part + learned_part)?.maximum(1e-12f32)?.log()?;
            let weight = Tensor::from_vec(b_weight, n, &dev)?;
            let pg_loss = (log_p_final * weight)?.sum_all()?.neg()?;
            pg_loss_value = pg_loss.to_scalar::<f32>()? as f64;
            let loss = if cfg.entropy_coef > 0.0 {
                // Normalised like pg_loss: summed over decisions, averaged over rollouts.
                let h = ((&pi_sel * pi_sel.maximum(1e-12f32)?.log()?)?
                    .sum_all()?
                    .neg()?
                    / rollouts.len() as f64)?;
                (pg_loss - (h * cfg.entropy_coef)?)?
            } else {
                pg_loss
            };

            // ==== STEP: AdamW on W1, W2, W3, b ====
            opt.step(Some(&loss.backward()?))?;
        } else {
            pg_loss_value = 0.0;
            opt.step(None)?;
        }

        // ==== LOG: same keys every iteration ====
        let log = iteration_log(
            iteration,
            lambda,
            &rollouts,
            &batch_returns,
            &modes,
            pg_loss_value,
            n,
            t0,
        );
        if let Some(dir) = opts.run_dir {
            append_log(&dir.join(TRAIN_LOG_FILE), &log)?;
        }
        logs.push(log);

        // ==== CHECKPOINT: atomic; every `checkpoint_every` and at the end of the call ====
        let done = iteration + 1;
        let periodic = done.checked_rem(cfg.checkpoint_every) == Some(0);
        if let Some(dir) = opts.run_dir {
            if periodic || done == end {
                save_checkpoint(dir, done, &uar, &opt, cfg)?;
            }
        }
    }
    Ok(TrainOutcome {
        uar,
        iterations_done: end.max(start),
        logs,
    })
}

/// The episode of the `visit`-th episode slot: epoch-wise shuffles from (seed, epoch).
fn episode_at(visit: usize, n: usize, seed: u64) -> usize {
    let epoch = (visit / n) as u64;
    let mut order: Vec<usize> = (0..n).collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ epoch.wrapping_mul(0x9e37_79b9));
    order.shuffle(&mut rng);
    order[visit % n]
}

#[allow(clippy::too_many_arguments)]
fn iteration_log(
    iteration: usize,
    lambda: f64,
    rollouts: &[Rollout],
    returns: &[f64],
    modes: &ModeSet,
    pg_loss: f64,
    decisions: usize,
    t0: Instant,
) -> IterationLog {
    let k = rollouts.len().max(1) as f64;
    let mut calls: BTreeMap<String, f64> = modes
        .modes()
        .iter()
        .map(|m| (m.name().to_string(), 0.0))
        .collect();
    for r in rollouts {
        for (m, c) in &r.record.reasoning_calls {
            *calls.entry(m.name().to_string()).or_insert(0.0) += *c as f64 / k;
        }
    }
    let p_finals: Vec<f64> = rollouts
        .iter()
        .flat_map(|r| r.decisions.iter())
        .filter_map(|d| d.p_final.as_ref().map(|p| entropy(p)))
        .collect();
    IterationLog {
        iteration,
        lambda,
        mean_return: returns.iter().sum::<f64>() / k,
        success_rate: rollouts.iter().filter(|r| r.outcome.success).count() as f64 / k,
        reasoning_calls_per_episode: calls,
        reasoning_tokens_per_episode: rollouts
            .iter()
            .map(|r| r.record.reasoning_tokens as f64)
            .sum::<f64>()
            / k,
        mean_p_final_entropy: if p_finals.is_empty() {
            0.0
        } else {
            p_finals.iter().sum::<f64>() / p_finals.len() as f64
        },
        pg_loss,
        decisions,
        wall_ms: t0.elapsed().as_secs_f64() * 1e3,
    }
}

fn append_log(path: &Path, log: &IterationLog) -> Result<()> {
    ensure_parent(path)?;
    let mut line = serde_json::to_string(log).map_err(|e| CoreError::Json {
        path: path.to_path_buf(),
        what: "training log",
        source: e,
    })?;
    line.push('\n');
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| CoreError::io(path, e))?;
    f.write_all(line.as_bytes())
        .map_err(|e| CoreError::io(path, e))
}

/// Keeps only the log lines of iterations before `start` (lines written after the last
/// checkpoint of an interrupted run are redone on resume).
fn truncate_log(path: &Path, start: usize) -> Result<()> {
    if !path.exists() {
        return Ok(());
    }
    let text = std::fs::read_to_string(path).map_err(|e| CoreError::io(path, e))?;
    let mut kept = String::new();
    for line in text.lines() {
        let keep = serde_json::from_str::<IterationLog>(line).is_ok_and(|l| l.iteration < start);
        if keep {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    write_atomic(path, kept.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_order_is_a_permutation_per_epoch() {
        let mut seen: Vec<usize> = (0..7).map(|v| episode_at(v, 7, 3)).collect();
        seen.sort();
        assert_eq!(seen, (0..7).collect::<Vec<_>>());
        assert_eq!(episode_at(9, 7, 3), episode_at(9, 7, 3));
    }
}
