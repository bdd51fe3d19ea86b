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
//! With `credit = "branch"` (not the paper's) steps 2-4 are replaced by counterfactual
//! credit per decision. The model and the simulator are deterministic given a rollout's
//! seed, so a rollout can be replayed up to a decision and continued both ways:
//!
//! 2'. **branch**: from each rollout, `branch.decisions_per_rollout` decisions k are drawn;
//!     each is replayed twice with the rollout's seed, its decisions before k forced
//!     ([`crate::agent::Script`]), at k once without reasoning and once in a mode (the
//!     most probable mode of p_final there), and after k without reasoning
//!     (`branch.continuation = "none"`, default: the value of this one call given the
//!     calls before it) or by the argmax of p_final at the iteration's lambda
//!     (`"policy"`);
//! 3'. **advantages**: `A_k = R(reason at k) - R(no reasoning at k)`, the two replays'
//!     returns (their shared prefix cancels), in metres (for the policy gradient divided
//!     by the root mean square of the iteration's A_k);
//! 4'. **fit**: by default the logit margin `p_mode(mode) - p_mode(none)` is fitted to
//!     `branch.logits_per_metre x A_k` by ridge regression over the branches of the last
//!     `branch.buffer_iterations` iterations (closed form; the block learns the value of
//!     reasoning at a state, and pi_sel follows it);
//!     or (`branch.loss = "policy_gradient"`, AdamW steps)
//!     `-(1/#branches) sum_k A_k (pi_sel(mode | s_k) - pi_sel(none | s_k))`, the
//!     policy gradient with both actions' values known at s_k; each decision gets its own,
//!     signed signal instead of a share of one episode-level advantage, which is what made
//!     the group loss collapse onto "never reason" (Thinkless and AdaCoT report the same
//!     collapse for a think / no-think token trained on the whole response's advantage).
//!     Heuristic-to-RL stays the procedure: rollouts sample p_final with lambda annealed
//!     1 -> 0, so the prior chooses the states and the earlier calls early on.
//!
//! Episode order: the episodes are shuffled once per epoch with an RNG from (seed, epoch);
//! the g-th rollout of the j-th episode visit has rollout index `j G + g`. Nothing else is
//! random, so a resumed run reproduces an uninterrupted one bit for bit. Fine-tuning the
//! base model ([`crate::NavModel::trainable_parameters`]) is not implemented yet: it needs
//! differentiable action log-probabilities from the model.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use candle_core::{Device, Tensor};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::adamw::{AdamW, AdamWParams};
use crate::agent::{Agent, Rollout};
use crate::agent::{Script, Scripts};
use crate::checkpoint::{check_same_config, load_checkpoint, save_checkpoint};
use crate::config::{BranchLoss, Continuation, Credit, Selection, TrainConfig};
use crate::env::EnvSource;
use crate::error::{CoreError, Result};
use crate::history::EntropyHistory;
use crate::io::write_json;
use crate::mode::ModeSet;
use crate::model::NavModel;
use crate::reward::{group_advantages, group_returns};
use crate::schedule::{entropy, lambda_at};
use crate::trigger::{threshold_index, Trigger};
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
    /// Branched decisions of the iteration (branch credit; 0 otherwise).
    #[serde(default)]
    pub branches: usize,
    /// Mean return gain of reasoning at the branched decisions, metres.
    #[serde(default)]
    pub branch_gain_mean: f64,
    /// Share of branched decisions where reasoning returned more.
    #[serde(default)]
    pub branch_gain_positive: f64,
    /// Mean pi_sel reasoning mass at the branched decisions before the step.
    #[serde(default)]
    pub branch_pi_reason: f64,
}

/// Rollout indices of replays start here (ordinary rollouts count up from 0).
const REPLAY_BASE: u64 = 1 << 62;

/// The branch credit of one iteration: the decisions branched and the two replays' returns.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Branches {
    /// (rollout position in the iteration, decision index k, reasoning output at k).
    pub at: Vec<(usize, usize, usize)>,
    /// `R(reason at k) - R(none at k)` per branch.
    pub gains: Vec<f64>,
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
pub fn training_agent(cfg: &TrainConfig, modes: &ModeSet, uar: &UarBlock, lambda: f64) -> Agent {
    Agent {
        modes: modes.clone(),
        uar: Some(uar.clone()),
        trigger: Trigger::training(cfg.trigger, lambda),
        prior: cfg.prior,
        cfg: cfg.agent,
        success_distance: cfg.reward.success_distance,
        seed: cfg.seed,
        scripts: None,
    }
}

/// The UAR block's sizes for `cfg` on a model with `feature_dims`.
pub fn uar_dims(
    cfg: &TrainConfig,
    modes: &ModeSet,
    feature_dims: crate::model::FeatureDims,
) -> UarDims {
    UarDims {
        history: EntropyHistory::feature_len(&cfg.agent.history, modes.num_outputs()),
        obs: feature_dims.obs,
        instr: feature_dims.instr,
        outputs: modes.num_outputs(),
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
    mut rollout: impl FnMut(&Agent, &[(usize, u64)]) -> Result<Vec<Rollout>>,
) -> Result<TrainOutcome> {
    // ==== setup: modes, UAR block, optimizer (or the checkpoint's) ====
    cfg.validate()?;
    if num_episodes == 0 {
        return Err(CoreError::config("train.episodes", "no training episodes"));
    }
    let modes = ModeSet::from_kind(&cfg.modes)?;
    let dims = uar_dims(cfg, &modes, feature_dims);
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
    let mut buffer = BranchBuffer::default();
    let (uar, mut opt, start) = match restored {
        Some(r) => {
            if let Some(dir) = opts.run_dir {
                check_same_config(dir, &r.meta.config, cfg)?;
            }
            if let Some(t) = &r.state {
                // A restored checkpoint always has its run directory; the state file's name
                // is only for the errors.
                let file = r.meta.state_file.as_deref().unwrap_or_default();
                let path = opts.run_dir.map_or_else(|| file.into(), |d| d.join(file));
                buffer = BranchBuffer::from_tensors(t, dims, &path)?;
            }
            (r.uar, r.opt, r.meta.iterations_done)
        }
        None => {
            let uar = UarBlock::new(dims, cfg.uar.init_std, cfg.seed)?;
            uar.add_reason_bias(cfg.uar.reason_bias)?;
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
        check_came_back("rollouts", rollouts.len(), jobs.len())?;

        let mut batch_returns = Vec::with_capacity(rollouts.len());
        let mut branches = Branches::default();
        let mut branch_pi_reason = 0.0;
        let (pg_loss_value, n) = match cfg.credit {
            Credit::Group => group_step(cfg, &uar, &mut opt, &rollouts, &mut batch_returns)?,
            Credit::Branch => {
                for chunk in rollouts.chunks(group) {
                    batch_returns.extend(chunk_returns(chunk, cfg));
                }
                // ==== BRANCH (2'): replay sampled decisions both ways ====
                branches = branch_rollouts(
                    cfg,
                    &modes,
                    &uar,
                    lambda,
                    iteration,
                    &jobs,
                    &rollouts,
                    &mut rollout,
                )?;
                // ==== ADVANTAGES into the buffer of the last iterations ====
                buffer.push(iteration, &rollouts, &branches)?;
                buffer.keep_from(iteration + 1 - cfg.branch.buffer_iterations.min(iteration + 1));
                // ==== LOSS (3'-4') over the buffer, STEP(s) ====
                let (loss, pi_reason) = branch_step(cfg, &uar, &mut opt, &buffer)?;
                branch_pi_reason = pi_reason;
                (loss, buffer.rows.len())
            }
        };

        // ==== LOG: same keys every iteration ====
        let mut log = iteration_log(
            iteration,
            lambda,
            &rollouts,
            &batch_returns,
            &modes,
            pg_loss_value,
            n,
            t0,
        );
        if !branches.gains.is_empty() {
            let k = branches.gains.len() as f64;
            log.branches = branches.gains.len();
            log.branch_gain_mean = branches.gains.iter().sum::<f64>() / k;
            log.branch_gain_positive =
                branches.gains.iter().filter(|g| **g > 0.0).count() as f64 / k;
            log.branch_pi_reason = branch_pi_reason;
        }
        if let Some(dir) = opts.run_dir {
            append_log(&dir.join(TRAIN_LOG_FILE), &log)?;
        }
        logs.push(log);

        // ==== CHECKPOINT: atomic; every `checkpoint_every` and at the end of the call ====
        let done = iteration + 1;
        let periodic = done.checked_rem(cfg.checkpoint_every) == Some(0);
        if let Some(dir) = opts.run_dir {
            if periodic || done == end {
                let state = (cfg.credit == Credit::Branch).then(|| buffer.to_tensors(dims));
                save_checkpoint(dir, done, &uar, &opt, cfg, state.transpose()?.as_ref())?;
            }
        }
    }
    Ok(TrainOutcome {
        uar,
        iterations_done: end.max(start),
        logs,
    })
}

/// Steps 2-5 of the paper's procedure: group returns and advantages, the loss over every
/// sampled decision, the AdamW step. Returns the loss and the decisions in it.
fn group_step(
    cfg: &TrainConfig,
    uar: &UarBlock,
    opt: &mut AdamW,
    rollouts: &[Rollout],
    batch_returns: &mut Vec<f64>,
) -> Result<(f64, usize)> {
    // ==== RETURNS (Eq. 10-12) and GROUP ADVANTAGES, one group per episode ====
    let mut batch_advantages = Vec::with_capacity(rollouts.len());
    for chunk in rollouts.chunks(cfg.group_size) {
        let returns = chunk_returns(chunk, cfg);
        batch_advantages.extend(group_advantages(&returns, cfg.reward.advantage_eps));
        batch_returns.extend(returns);
    }

    // ==== LOSS: pg_loss = -(1/#rollouts) sum_g A_g sum_t ln p_final(m_t) ====
    let mut b_inputs = Vec::new();
    let (mut b_onehot, mut b_prior, mut b_lambda, mut b_weight) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let n_out = uar.dims().outputs;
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
    if n == 0 {
        opt.step(None)?;
        return Ok((0.0, 0));
    }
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
    let pg_loss_value = pg_loss.to_scalar::<f32>()? as f64;
    let loss = with_entropy_bonus(cfg, pg_loss, &pi_sel, rollouts.len())?;

    // ==== STEP: AdamW on W1, W2, W3, b ====
    opt.step(Some(&loss.backward()?))?;
    Ok((pg_loss_value, n))
}

/// `loss - entropy_coef (1/norm) sum H(pi_sel)` (normalised like the policy-gradient term).
fn with_entropy_bonus(
    cfg: &TrainConfig,
    loss: Tensor,
    pi_sel: &Tensor,
    norm: usize,
) -> Result<Tensor> {
    if cfg.entropy_coef <= 0.0 {
        return Ok(loss);
    }
    let h = ((pi_sel * pi_sel.maximum(1e-12f32)?.log()?)?
        .sum_all()?
        .neg()?
        / norm.max(1) as f64)?;
    Ok((loss - (h * cfg.entropy_coef)?)?)
}

/// Step 2' of the branch credit: draws the decisions to branch from every rollout of the
/// iteration (`rollouts[i]` ran job `jobs[i]`) and replays each both ways (see the module
/// doc); public so that its replays can be checked against rollouts run by hand. Replays run through `rollout` like the
/// iteration's own rollouts, with an agent whose [`Scripts`] force their prefixes.
#[allow(clippy::too_many_arguments)]
pub fn branch_rollouts(
    cfg: &TrainConfig,
    modes: &ModeSet,
    uar: &UarBlock,
    lambda: f64,
    iteration: usize,
    jobs: &[(usize, u64)],
    rollouts: &[Rollout],
    rollout: &mut impl FnMut(&Agent, &[(usize, u64)]) -> Result<Vec<Rollout>>,
) -> Result<Branches> {
    let mut scripts = Scripts::new();
    let mut replay_jobs = Vec::new();
    let mut branches = Branches::default();
    let mut next = REPLAY_BASE;
    for (pos, (r, &(episode, index))) in rollouts.iter().zip(jobs).enumerate() {
        let n = r.decisions.len();
        if n == 0 {
            continue;
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
            cfg.seed
                ^ 0x6272_616e_6368_0000
                ^ index.wrapping_mul(0x9e37_79b9_7f4a_7c15)
                ^ (iteration as u64).rotate_left(32),
        );
        let mut ks = rand::seq::index::sample(&mut rng, n, cfg.branch.decisions_per_rollout.min(n))
            .into_vec();
        ks.sort_unstable();
        for k in ks {
            let prefix: Vec<usize> = r.decisions[..k].iter().map(|d| d.index).collect();
            // The most probable mode of p_final there (the only mode with one enabled).
            let mode = r.decisions[k]
                .p_final
                .as_deref()
                .filter(|p| p.len() == modes.num_outputs())
                .map_or(1, |p| threshold_index(p, 0.0));
            for arm in [0, mode] {
                let mut forced = prefix.clone();
                forced.push(arm);
                let after = match cfg.branch.continuation {
                    Continuation::None => Some(0),
                    Continuation::Policy => None,
                };
                scripts.insert(
                    next,
                    Script {
                        seed_of: index,
                        forced,
                        after,
                    },
                );
                replay_jobs.push((episode, next));
                next += 1;
            }
            branches.at.push((pos, k, mode));
        }
    }
    if replay_jobs.is_empty() {
        return Ok(branches);
    }
    let mut trigger = Trigger::training(cfg.trigger, lambda);
    trigger.selection = Selection::Argmax;
    let agent = Agent {
        trigger,
        scripts: Some(scripts),
        ..training_agent(cfg, modes, uar, lambda)
    };
    let replays = rollout(&agent, &replay_jobs)?;
    check_came_back("replays", replays.len(), replay_jobs.len())?;
    for pair in replays.chunks(2) {
        let returns = chunk_returns(pair, cfg);
        branches.gains.push(returns[1] - returns[0]);
    }
    Ok(branches)
}

/// Eq. 12 returns of rollouts that form one group (of one episode).
fn chunk_returns(chunk: &[Rollout], cfg: &TrainConfig) -> Vec<f64> {
    let outcomes: Vec<_> = chunk.iter().map(|r| r.outcome.clone()).collect();
    group_returns(&outcomes, &cfg.reward)
}

/// `rollout` must return one rollout per job, in order.
fn check_came_back(what: &str, got: usize, jobs: usize) -> Result<()> {
    if got == jobs {
        return Ok(());
    }
    // The rollout function is the caller's: a wrong count breaks its documented contract.
    Err(CoreError::invariant(format!(
        "the rollout function returned {got} {what} for {jobs} jobs (one per job, in order)"
    )))
}

/// One branched decision kept for the regression: its inputs, the reasoning output taken
/// and the advantage (f32, as the checkpoint stores it, so a resumed run fits the same
/// numbers).
#[derive(Debug, Clone, PartialEq)]
struct BufferedBranch {
    iteration: usize,
    history: Vec<f32>,
    obs: Vec<f32>,
    instr: Vec<f32>,
    mode: usize,
    gain: f32,
}

/// The branched decisions of the last `branch.buffer_iterations` iterations: each step
/// fits all of them, so one iteration's few dozen branches do not jerk the block around
/// (a fitted value over recent on-policy data rather than one noisy minibatch).
#[derive(Debug, Clone, Default, PartialEq)]
struct BranchBuffer {
    rows: Vec<BufferedBranch>,
}

impl BranchBuffer {
    fn push(&mut self, iteration: usize, rollouts: &[Rollout], b: &Branches) -> Result<()> {
        for (&(pos, k, mode), gain) in b.at.iter().zip(&b.gains) {
            let s = rollouts[pos].samples.get(k).ok_or_else(|| {
                CoreError::invariant(format!(
                    "train.branch: rollout {pos} has no training sample at decision {k}"
                ))
            })?;
            self.rows.push(BufferedBranch {
                iteration,
                history: s.history.clone(),
                obs: s.obs.clone(),
                instr: s.instr.clone(),
                mode,
                gain: *gain as f32,
            });
        }
        Ok(())
    }

    /// Drops the rows of iterations before `first`.
    fn keep_from(&mut self, first: usize) {
        self.rows.retain(|r| r.iteration >= first);
    }

    fn to_tensors(&self, d: UarDims) -> Result<std::collections::HashMap<String, Tensor>> {
        let n = self.rows.len();
        let dev = Device::Cpu;
        let cat = |f: &dyn Fn(&BufferedBranch) -> &[f32]| -> Vec<f32> {
            self.rows
                .iter()
                .flat_map(|r| f(r).iter().copied())
                .collect()
        };
        let meta: Vec<u32> = self
            .rows
            .iter()
            .flat_map(|r| [r.iteration as u32, r.mode as u32])
            .collect();
        let gains: Vec<f32> = self.rows.iter().map(|r| r.gain).collect();
        Ok([
            (
                "history",
                Tensor::from_vec(cat(&|r| &r.history), (n, d.history), &dev)?,
            ),
            ("obs", Tensor::from_vec(cat(&|r| &r.obs), (n, d.obs), &dev)?),
            (
                "instr",
                Tensor::from_vec(cat(&|r| &r.instr), (n, d.instr), &dev)?,
            ),
            ("iteration_mode", Tensor::from_vec(meta, (n, 2), &dev)?),
            ("gain", Tensor::from_vec(gains, n, &dev)?),
        ]
        .into_iter()
        .map(|(k, v)| (format!("branch_buffer.{k}"), v))
        .collect())
    }

    /// The buffer saved in the state file `path` (named in every error).
    fn from_tensors(
        t: &std::collections::HashMap<String, Tensor>,
        d: UarDims,
        path: &std::path::Path,
    ) -> Result<Self> {
        let bad = |problem: String| CoreError::Checkpoint {
            path: path.to_path_buf(),
            problem,
        };
        let get = |k: &str| {
            t.get(&format!("branch_buffer.{k}")).ok_or_else(|| {
                bad(format!(
                    "the state file lacks branch_buffer.{k}; start a new run"
                ))
            })
        };
        let rows2 = |k: &str, w: usize| -> Result<Vec<Vec<f32>>> {
            let x = get(k)?;
            if x.dims().len() != 2 || x.dims()[1] != w {
                return Err(bad(format!(
                    "branch_buffer.{k} has shape {:?}, expected [n, {w}]",
                    x.dims()
                )));
            }
            Ok(x.to_vec2::<f32>()?)
        };
        let (h, o, i) = (
            rows2("history", d.history)?,
            rows2("obs", d.obs)?,
            rows2("instr", d.instr)?,
        );
        let meta = get("iteration_mode")?.to_vec2::<u32>()?;
        let gains = get("gain")?.to_vec1::<f32>()?;
        let n = gains.len();
        if [h.len(), o.len(), i.len(), meta.len()]
            .iter()
            .any(|&m| m != n)
        {
            return Err(bad("branch_buffer tensors disagree in length".into()));
        }
        let rows = (0..n)
            .map(|k| BufferedBranch {
                iteration: meta[k][0] as usize,
                history: h[k].clone(),
                obs: o[k].clone(),
                instr: i[k].clone(),
                mode: meta[k][1] as usize,
                gain: gains[k],
            })
            .collect();
        Ok(BranchBuffer { rows })
    }
}

/// Steps 3'-4' and the AdamW step(s) of the branch credit over the buffer; returns the
/// loss of the first step and the mean pi_sel reasoning mass at the newest iteration's
/// branched states before it.
fn branch_step(
    cfg: &TrainConfig,
    uar: &UarBlock,
    opt: &mut AdamW,
    buffer: &BranchBuffer,
) -> Result<(f64, f64)> {
    let rows = &buffer.rows;
    let n = rows.len();
    if n == 0 {
        opt.step(None)?;
        return Ok((0.0, 0.0));
    }
    let newest = rows.iter().map(|r| r.iteration).max().unwrap_or(0);
    let rms = (rows.iter().map(|r| (r.gain as f64).powi(2)).sum::<f64>() / n as f64).sqrt();
    let n_out = uar.dims().outputs;
    let mut inputs = Vec::with_capacity(n);
    let mut select = Vec::with_capacity(n * n_out); // +1 at the mode, -1 at "none"
    let mut targets = Vec::with_capacity(n);
    let mut newest_rows = Vec::new();
    for (k, r) in rows.iter().enumerate() {
        inputs.push(UarInput {
            history: &r.history,
            obs: &r.obs,
            instr: &r.instr,
        });
        // In metres x logits_per_metre for the regression (the margin is then the value of
        // reasoning there); in units of the buffer's rms for the policy gradient.
        let g = r.gain as f64;
        targets.push(match cfg.branch.loss {
            BranchLoss::Ridge => (g * cfg.branch.logits_per_metre) as f32,
            BranchLoss::PolicyGradient if rms > 0.0 => (g / rms) as f32,
            BranchLoss::PolicyGradient => 0.0,
        });
        select.extend((0..n_out).map(|j| match j {
            0 => -1f32,
            j if j == r.mode => 1.0,
            _ => 0.0,
        }));
        if r.iteration == newest {
            newest_rows.push(k as u32);
        }
    }
    let dev = Device::Cpu;
    let batch = uar.batch(&inputs)?;
    let select = Tensor::from_vec(select, (n, n_out), &dev)?;
    let targets = Tensor::from_vec(targets, n, &dev)?;
    let newest_rows = Tensor::from_vec(newest_rows.clone(), newest_rows.len(), &dev)?;
    let mut first = None;
    let mut reason_mass = 0.0;
    let steps = match cfg.branch.loss {
        BranchLoss::Ridge => 1,
        BranchLoss::PolicyGradient => cfg.branch.steps_per_iteration.max(1),
    };
    for _ in 0..steps {
        let logits = uar.forward(&batch)?; // [n, |M|+1]
        let pi_sel = candle_nn::ops::softmax(&logits, 1)?;
        let loss = match cfg.branch.loss {
            // -(1/n) sum A (pi_sel(m) - pi_sel(none))
            BranchLoss::PolicyGradient => {
                let diff = (&pi_sel * &select)?.sum(1)?;
                ((diff * &targets)?.sum_all()? / n as f64)?.neg()?
            }
            // (1/n) sum (p_mode(m) - p_mode(none) - target)^2, before the fit
            BranchLoss::Ridge => {
                let margin = (&logits * &select)?.sum(1)?;
                ((margin - &targets)?.sqr()?.sum_all()? / n as f64)?
            }
        };
        if first.is_none() {
            first = Some(loss.to_scalar::<f32>()? as f64);
            let newest_pi = pi_sel.index_select(&newest_rows, 0)?;
            reason_mass = newest_pi
                .narrow(1, 1, n_out - 1)?
                .sum_all()?
                .to_scalar::<f32>()? as f64
                / newest_rows.dims1()?.max(1) as f64;
        }
        match cfg.branch.loss {
            BranchLoss::Ridge => {
                fit_ridge(cfg, uar, buffer)?;
                opt.step(None)?; // the step counter still counts iterations
            }
            BranchLoss::PolicyGradient => {
                let loss = with_entropy_bonus(cfg, loss, &pi_sel, n)?;
                opt.step(Some(&loss.backward()?))?;
            }
        }
    }
    Ok((first.unwrap_or(0.0), reason_mass))
}

/// The ridge fit of [`BranchLoss::Ridge`]: for each reasoning output m with rows in the
/// buffer, `margin_m(x) = w . x + c` fitted to `logits_per_metre x gain` on m's rows, on
/// standardised inputs (a constant column is left out; with `branch.history_only` the
/// observation and instruction columns too) with penalty `ridge x rows` on the
/// weights but not the intercept, then written back in raw units as output m's row; output
/// 0 ("none") stays at zero, so the margin is m's logit.
fn fit_ridge(cfg: &TrainConfig, uar: &UarBlock, buffer: &BranchBuffer) -> Result<()> {
    let d = uar.dims();
    let width = d.history + d.obs + d.instr;
    uar.set_output(0, &vec![0.0; width], 0.0)?;
    for m in 1..d.outputs {
        let rows: Vec<&BufferedBranch> = buffer.rows.iter().filter(|r| r.mode == m).collect();
        if rows.is_empty() {
            continue;
        }
        let n = rows.len() as f64;
        let x: Vec<Vec<f64>> = rows
            .iter()
            .map(|r| {
                r.history
                    .iter()
                    .chain(&r.obs)
                    .chain(&r.instr)
                    .map(|v| *v as f64)
                    .collect()
            })
            .collect();
        let y: Vec<f64> = rows
            .iter()
            .map(|r| r.gain as f64 * cfg.branch.logits_per_metre)
            .collect();
        let mean: Vec<f64> = (0..width)
            .map(|j| x.iter().map(|r| r[j]).sum::<f64>() / n)
            .collect();
        let sd: Vec<f64> = (0..width)
            .map(|j| (x.iter().map(|r| (r[j] - mean[j]).powi(2)).sum::<f64>() / n).sqrt())
            .collect();
        let inputs = if cfg.branch.history_only {
            d.history
        } else {
            width
        };
        let used: Vec<usize> = (0..inputs).filter(|&j| sd[j] > 1e-9).collect();
        let y_mean = y.iter().sum::<f64>() / n;
        let k = used.len();
        // Normal equations (Z'Z + ridge n I) w = Z'(y - mean y).
        let mut a = vec![0.0; k * k];
        let mut rhs = vec![0.0; k];
        for (r, yr) in x.iter().zip(&y) {
            let z: Vec<f64> = used.iter().map(|&j| (r[j] - mean[j]) / sd[j]).collect();
            for p in 0..k {
                rhs[p] += z[p] * (yr - y_mean);
                for q in 0..=p {
                    a[p * k + q] += z[p] * z[q];
                }
            }
        }
        for p in 0..k {
            a[p * k + p] += cfg.branch.ridge * n;
            for q in 0..p {
                a[q * k + p] = a[p * k + q];
            }
        }
        let w = solve_spd(&mut a, &mut rhs, k).ok_or_else(|| {
            CoreError::config(
                "train.branch.ridge",
                "the ridge system is not positive definite",
            )
        })?;
        let mut raw = vec![0f32; width];
        let mut intercept = y_mean;
        for (p, &j) in used.iter().enumerate() {
            raw[j] = (w[p] / sd[j]) as f32;
            intercept -= w[p] / sd[j] * mean[j];
        }
        uar.set_output(m, &raw, intercept as f32)?;
    }
    Ok(())
}

/// Solves `a x = b` for a symmetric positive definite `k x k` matrix by Cholesky
/// factorisation in place; `None` when it is not positive definite.
fn solve_spd(a: &mut [f64], b: &mut [f64], k: usize) -> Option<Vec<f64>> {
    // a = L L' (L in the lower triangle).
    for j in 0..k {
        let mut d = a[j * k + j];
        for p in 0..j {
            d -= a[j * k + p] * a[j * k + p];
        }
        if d <= 0.0 {
            return None;
        }
        let d = d.sqrt();
        a[j * k + j] = d;
        for i in j + 1..k {
            let mut s = a[i * k + j];
            for p in 0..j {
                s -= a[i * k + p] * a[j * k + p];
            }
            a[i * k + j] = s / d;
        }
    }
    // L y = b, then L' x = y.
    for i in 0..k {
        let mut s = b[i];
        for p in 0..i {
            s -= a[i * k + p] * b[p];
        }
        b[i] = s / a[i * k + i];
    }
    for i in (0..k).rev() {
        let mut s = b[i];
        for p in i + 1..k {
            s -= a[p * k + i] * b[p];
        }
        b[i] = s / a[i * k + i];
    }
    Some(b.to_vec())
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
        branches: 0,
        branch_gain_mean: 0.0,
        branch_gain_positive: 0.0,
        branch_pi_reason: 0.0,
    }
}

fn append_log(path: &Path, log: &IterationLog) -> Result<()> {
    adanav_sim::jsonl::append_line(path, log).map_err(|e| CoreError::io(path, e))
}

/// Keeps only the log lines of iterations before `start` (lines written after the last
/// checkpoint of an interrupted run are redone on resume).
fn truncate_log(path: &Path, start: usize) -> Result<()> {
    adanav_sim::jsonl::retain_lines(path, |l: &IterationLog| l.iteration < start)
        .map_err(|e| CoreError::io(path, e))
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
