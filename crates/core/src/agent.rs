//! The batched agent loop (AdaNav's inference procedure): a batch of episodes advanced in
//! lock-step. At each decision step of an episode:
//!
//! 1. `model.act` drafts an action; its action entropy H_t (Eq. 5) is pushed onto the
//!    entropy history;
//! 2. the history features, o_t and I go through the UAR block (one batched forward for
//!    every episode deciding now), the trigger turns them into p_final and a mode m_t;
//! 3. if m_t is a mode, `model.reason(m_t)` runs (its text stays in the episode's context)
//!    and `model.act` runs again; the reasoning-conditioned action replaces the draft (both
//!    entropies are kept in [`StepDecision`]; the record's `entropy` is the draft's, the
//!    value the trigger decided on);
//! 4. the action text's primitives are queued and the env executes one primitive per env
//!    step. While primitives of an earlier action text are queued, the model is not called
//!    (NaVILA semantics: "move forward 75 cm" is three forward steps decided once).
//!
//! One [`StepRecord`] is written per env step; the model-call fields (entropy, mode, tokens,
//! texts, `model_ms`) are filled on the env step where the call happened and left empty on
//! steps that only drain the queue. The frames of those steps reach the model through
//! [`crate::NavModel::observe`], so a model's frame history holds every step's frame. Every rollout's randomness comes from
//! [`rollout_seed`]`(root seed, episode id, rollout index)`, so results do not depend on the
//! batch composition or on thread scheduling.

use std::collections::VecDeque;
use std::time::Instant;

use adanav_eval::{EpisodeRecord, StepRecord};
use adanav_sim::Action;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::{AgentConfig, PriorConfig};
use crate::entropy::{action_entropy, ActionEntropy};
use crate::env::NavEnv;
use crate::error::{CoreError, Result};
use crate::history::EntropyHistory;
use crate::mode::ModeSet;
use crate::model::{ActOutput, ActRequest, EpisodeStart, NavModel, ReasonRequest};
use crate::reward::{RewardStep, RolloutOutcome};
use crate::trigger::Trigger;
use crate::uar::{UarBlock, UarInput};

/// The seed of one rollout: a hash of (root seed, episode id, rollout index).
pub fn rollout_seed(root: u64, episode_id: &str, rollout_index: u64) -> u64 {
    // FNV-1a of the id, then splitmix64 mixing with the other two parts.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in episode_id.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    splitmix64(splitmix64(root ^ splitmix64(h)) ^ rollout_index.wrapping_mul(0x9e37_79b9_7f4a_7c15))
}

/// The trigger's random stream of the rollout with seed `rollout_seed` (heuristic mode
/// picks, random triggers, sampled selection): public so that a step-by-step trigger outside
/// the loop draws the same decisions.
pub fn decision_rng(rollout_seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(splitmix64(rollout_seed ^ 0xa6e7_0000_0000_0001))
}

fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// One lambda-based decision as training needs it (inputs, prior, lambda, chosen index).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DecisionSample {
    /// Entropy-history features.
    pub history: Vec<f32>,
    /// Observation features o_t.
    pub obs: Vec<f32>,
    /// Instruction features I.
    pub instr: Vec<f32>,
    /// p_prior.
    pub prior: Vec<f64>,
    /// lambda used.
    pub lambda: f64,
    /// Chosen output index m_t.
    pub index: usize,
    /// ln p_final(m_t) at rollout time.
    pub log_prob: f64,
}

/// Core-side data of one model decision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepDecision {
    /// Index of the env step (in `record.steps`) where the decision happened.
    pub env_step: usize,
    /// Entropy of the draft action.
    pub draft_entropy: ActionEntropy,
    /// Entropy of the reasoning-conditioned action, when the step reasoned.
    pub final_entropy: Option<ActionEntropy>,
    /// Chosen output index (0 = no reasoning).
    pub index: usize,
    /// p_final, for the lambda-based triggers.
    pub p_final: Option<Vec<f64>>,
}

/// Everything one rollout produced.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Rollout {
    /// The episode record (eval's type).
    pub record: EpisodeRecord,
    /// What the rewards need.
    pub outcome: RolloutOutcome,
    /// One entry per model decision.
    pub decisions: Vec<StepDecision>,
    /// Training samples (lambda-based triggers only).
    pub samples: Vec<DecisionSample>,
    /// The rollout's seed.
    pub seed: u64,
}

/// What the agent loop needs besides the model and the envs.
#[derive(Debug, Clone, Copy)]
pub struct Agent<'a> {
    /// Enabled modes.
    pub modes: &'a ModeSet,
    /// The UAR block (needed when the trigger uses pi_sel).
    pub uar: Option<&'a UarBlock>,
    /// The trigger policy.
    pub trigger: Trigger,
    /// The prior.
    pub prior: PriorConfig,
    /// Loop settings.
    pub cfg: AgentConfig,
    /// Success radius, metres.
    pub success_distance: f64,
    /// Root seed.
    pub seed: u64,
}

struct ModelInfo {
    entropy: ActionEntropy,
    mode_index: usize,
    reasoning_tokens: u32,
    reasoning_text: Option<String>,
    action_tokens: u32,
    action_text: String,
    model_ms: f64,
}

fn check_len(call: &'static str, got: usize, want: usize) -> Result<()> {
    if got == want {
        Ok(())
    } else {
        Err(CoreError::Model {
            call,
            episode_id: String::new(),
            problem: format!("returned {got} outputs for {want} requests"),
        })
    }
}

/// How full the slots of one [`Agent::run_stream`] were.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StreamStats {
    /// Slots of the run.
    pub slots: usize,
    /// Rounds of the loop (each running episode takes one env step per round).
    pub rounds: u64,
    /// Env steps taken over all episodes.
    pub env_steps: u64,
}

impl StreamStats {
    /// Mean share of the slots that held a running episode per round, in [0, 1] (0 for a
    /// run without rounds). Chunked batches that wait for their longest episode score low;
    /// continuous batching stays near 1 until the input runs out.
    pub fn occupancy(&self) -> f64 {
        let cap = self.rounds as f64 * self.slots as f64;
        if cap > 0.0 {
            self.env_steps as f64 / cap
        } else {
            0.0
        }
    }
}

/// One episode running in a slot of [`Agent::run_stream`].
struct Running<E: NavEnv> {
    /// Position of the episode in the input order.
    input: usize,
    env: E,
    obs: E::Obs,
    rollout: Rollout,
    /// The agent's own random stream, distinct from the seed the model samples with.
    rng: ChaCha8Rng,
    hist: EntropyHistory,
    /// Primitives of the last action text still to execute.
    queue: VecDeque<Action>,
    /// The model call to write into the next env step's record.
    pending: Option<ModelInfo>,
    decision_steps: u32,
    clock: Instant,
}

/// The running episode in slot `i` (the loop only indexes slots it found occupied).
fn occupied<E: NavEnv>(slots: &mut [Option<Running<E>>], i: usize) -> Result<&mut Running<E>> {
    slots
        .get_mut(i)
        .and_then(|s| s.as_mut())
        .ok_or_else(|| CoreError::config("agent", format!("slot {i} holds no episode")))
}

/// `act` requests for the current observations of `slots` (all occupied), in that order.
fn act_requests<'a, E: NavEnv>(
    running: &'a [Option<Running<E>>],
    slots: &[usize],
) -> Vec<ActRequest<'a, E::Obs>> {
    slots
        .iter()
        .filter_map(|&i| {
            let r = running.get(i)?.as_ref()?;
            Some(ActRequest {
                slot: i,
                obs: &r.obs,
            })
        })
        .collect()
}

impl Agent<'_> {
    /// Runs one batch of episodes to the end; `envs[i]` is paired with its rollout index.
    pub fn run_batch<M, E>(&self, model: &mut M, envs: Vec<(E, u64)>) -> Result<Vec<Rollout>>
    where
        M: NavModel,
        E: NavEnv<Obs = M::Obs>,
    {
        self.run_batch_with(model, envs, |_, _| Ok(()))
    }

    /// [`Agent::run_batch`], calling `on_done(i, rollout)` as soon as episode `i` of the batch
    /// ends, while the others are still running, so that a caller can persist each finished
    /// episode at once (a crash then loses only unfinished episodes).
    pub fn run_batch_with<M, E>(
        &self,
        model: &mut M,
        envs: Vec<(E, u64)>,
        mut on_done: impl FnMut(usize, &Rollout) -> Result<()>,
    ) -> Result<Vec<Rollout>>
    where
        M: NavModel,
        E: NavEnv<Obs = M::Obs>,
    {
        let n = envs.len();
        let mut out: Vec<Option<Rollout>> = (0..n).map(|_| None).collect();
        // One slot per episode (at least one, so that an empty batch is an empty result).
        self.run_stream(model, envs.into_iter().map(Ok), n.max(1), |i, r| {
            on_done(i, &r)?;
            out[i] = Some(r);
            Ok(())
        })?;
        out.into_iter()
            .enumerate()
            .map(|(i, r)| {
                r.ok_or_else(|| CoreError::config("agent", format!("episode {i} never ended")))
            })
            .collect()
    }

    /// Continuous batching: runs the episodes of `envs` (each paired with its rollout index)
    /// on `slots` model slots, starting the next episode in a slot the moment its episode
    /// ends, so that the batch stays full until the input runs out instead of waiting for
    /// the longest episode of each chunk. `on_done(i, rollout)` receives episode `i` (its
    /// position in `envs`) when it ends. Every rollout's randomness comes from its own seed,
    /// so the rollouts equal those of [`Agent::run_batch`] for any `slots`. Returns how full
    /// the slots were.
    pub fn run_stream<M, E>(
        &self,
        model: &mut M,
        envs: impl IntoIterator<Item = Result<(E, u64)>>,
        slots: usize,
        mut on_done: impl FnMut(usize, Rollout) -> Result<()>,
    ) -> Result<StreamStats>
    where
        M: NavModel,
        E: NavEnv<Obs = M::Obs>,
    {
        if self.trigger.needs_uar() && self.uar.is_none() {
            return Err(CoreError::config(
                "trigger.kind",
                "this trigger needs a UAR block (train one or load its weights)",
            ));
        }
        if slots == 0 {
            return Err(CoreError::config("batch", "must be at least 1"));
        }
        let mut feed = envs.into_iter().enumerate();
        let mut running: Vec<Option<Running<E>>> = Vec::with_capacity(slots);
        for slot in 0..slots {
            match feed.next() {
                Some((input, env)) => {
                    let r = self.start(model, slot, input, env?)?;
                    running.push(Some(r));
                }
                None => break,
            }
        }
        let mut stats = StreamStats {
            slots,
            ..StreamStats::default()
        };
        while running.iter().any(|r| r.is_some()) {
            self.decide(model, &mut running)?;
            stats.rounds += 1;
            stats.env_steps += running.iter().filter(|r| r.is_some()).count() as u64;
            let ended = self.step_envs(model, &mut running)?;
            if ended.is_empty() {
                continue;
            }
            model.end(&ended)?;
            for slot in ended {
                if let Some(r) = running[slot].take() {
                    on_done(r.input, r.rollout)?;
                }
                if let Some((input, env)) = feed.next() {
                    running[slot] = Some(self.start(model, slot, input, env?)?);
                }
            }
        }
        Ok(stats)
    }

    /// Starts episode `input` in `slot`: the model's context, the env's reset, the record.
    fn start<M, E>(
        &self,
        model: &mut M,
        slot: usize,
        input: usize,
        (mut env, rollout_index): (E, u64),
    ) -> Result<Running<E>>
    where
        M: NavModel,
        E: NavEnv<Obs = M::Obs>,
    {
        let seed = rollout_seed(self.seed, env.episode_id(), rollout_index);
        model.begin(
            slot,
            &EpisodeStart {
                episode_id: env.episode_id().to_string(),
                instruction: env.instruction().to_string(),
                seed,
            },
        )?;
        let clock = Instant::now();
        let obs = env.reset()?;
        let pose = env.pose();
        let rollout = Rollout {
            record: EpisodeRecord {
                episode_id: env.episode_id().to_string(),
                scene_id: env.scene_id().to_string(),
                start_position: pose.position,
                start_heading: pose.heading,
                ..EpisodeRecord::default()
            },
            outcome: RolloutOutcome {
                initial_distance: env.distance_to_goal(),
                steps: Vec::new(),
                success: false,
            },
            decisions: Vec::new(),
            samples: Vec::new(),
            seed,
        };
        Ok(Running {
            input,
            env,
            obs,
            rollout,
            rng: decision_rng(seed),
            hist: EntropyHistory::new(self.cfg.history, self.modes.num_outputs()),
            queue: VecDeque::new(),
            pending: None,
            decision_steps: 0,
            clock,
        })
    }

    /// Model decisions for the episodes whose queue ran dry: draft, UAR and trigger,
    /// reasoning and the reasoning-conditioned action, then the chosen text's primitives
    /// queued.
    fn decide<M, E>(&self, model: &mut M, running: &mut [Option<Running<E>>]) -> Result<()>
    where
        M: NavModel,
        E: NavEnv<Obs = M::Obs>,
    {
        let n_out = self.modes.num_outputs();
        let lambda = self.trigger.effective_lambda().unwrap_or(1.0);
        let need: Vec<usize> = (0..running.len())
            .filter(|&i| running[i].as_ref().is_some_and(|r| r.queue.is_empty()))
            .collect();
        if need.is_empty() {
            return Ok(());
        }
        let drafts = model.act(&act_requests(running, &need))?;
        check_len("act", drafts.len(), need.len())?;
        let mut feats = Vec::with_capacity(need.len());
        let mut entropies = Vec::with_capacity(need.len());
        for (&i, d) in need.iter().zip(&drafts) {
            let h = action_entropy(&d.distributions, self.cfg.entropy_bound);
            let r = occupied(running, i)?;
            r.hist.push(h.value);
            entropies.push(h);
            feats.push(r.hist.features());
        }
        let pi_sel = match (self.trigger.needs_uar(), self.uar) {
            (true, Some(uar)) => {
                let inputs: Vec<UarInput<'_>> = drafts
                    .iter()
                    .zip(&feats)
                    .map(|(d, f)| UarInput {
                        history: f,
                        obs: &d.obs_features,
                        instr: &d.instr_features,
                    })
                    .collect();
                Some(uar.probs(&inputs)?)
            }
            _ => None,
        };
        let mut reasoners: Vec<(usize, usize)> = Vec::new(); // (position in need, mode index)
        let mut chosen = Vec::with_capacity(need.len());
        for (k, &i) in need.iter().enumerate() {
            let pi = pi_sel.as_ref().map(|p| p[k].as_slice());
            let r = occupied(running, i)?;
            let dec = self.trigger.decide(
                r.decision_steps,
                &r.hist,
                pi,
                &self.prior,
                n_out,
                &mut r.rng,
            )?;
            r.hist.record_decision(dec.index);
            r.decision_steps += 1;
            if let (Some(p), Some(prior)) = (&dec.p_final, &dec.prior) {
                r.rollout.samples.push(DecisionSample {
                    history: feats[k].clone(),
                    obs: drafts[k].obs_features.clone(),
                    instr: drafts[k].instr_features.clone(),
                    prior: prior.clone(),
                    lambda,
                    index: dec.index,
                    log_prob: p[dec.index].ln(),
                });
            }
            if dec.index > 0 {
                reasoners.push((k, dec.index));
            }
            chosen.push(dec);
        }
        // Reason, then act again with the reasoning in context.
        let mut finals: Vec<Option<(ActOutput, ActionEntropy)>> =
            (0..need.len()).map(|_| None).collect();
        let mut reasons = Vec::new();
        if !reasoners.is_empty() {
            let rreqs: Vec<ReasonRequest> = reasoners
                .iter()
                .map(|&(k, m)| {
                    let mode = self.modes.mode_at(m).ok_or_else(|| {
                        CoreError::config("modes", format!("no mode at output {m}"))
                    })?;
                    Ok(ReasonRequest {
                        slot: need[k],
                        mode,
                    })
                })
                .collect::<Result<_>>()?;
            reasons = model.reason(&rreqs)?;
            check_len("reason", reasons.len(), rreqs.len())?;
            let again: Vec<usize> = reasoners.iter().map(|&(k, _)| need[k]).collect();
            let acts = model.act(&act_requests(running, &again))?;
            check_len("act", acts.len(), reasoners.len())?;
            for (&(k, _), a) in reasoners.iter().zip(acts) {
                let h = action_entropy(&a.distributions, self.cfg.entropy_bound);
                finals[k] = Some((a, h));
            }
        }
        let mut reason_iter = reasoners.iter().map(|r| r.0).zip(reasons);
        let mut next_reason = reason_iter.next();
        for (k, (draft, dec)) in drafts.into_iter().zip(chosen).enumerate() {
            let r = occupied(running, need[k])?;
            let mut info = ModelInfo {
                entropy: entropies[k],
                mode_index: dec.index,
                reasoning_tokens: 0,
                reasoning_text: None,
                action_tokens: draft.tokens,
                action_text: String::new(),
                model_ms: draft.wall_ms,
            };
            if next_reason.as_ref().is_some_and(|(rk, _)| *rk == k) {
                if let Some((_, out)) = next_reason.take() {
                    info.reasoning_tokens = out.tokens;
                    info.reasoning_text = Some(out.text);
                    info.model_ms += out.wall_ms;
                }
                next_reason = reason_iter.next();
            }
            let final_entropy = finals[k].as_ref().map(|(_, h)| *h);
            let action = match finals[k].take() {
                Some((a, _)) => {
                    info.action_tokens += a.tokens;
                    info.model_ms += a.wall_ms;
                    a
                }
                None => draft,
            };
            if action.actions.is_empty() {
                r.rollout.record.parse_failures += 1;
                r.queue.push_back(self.cfg.parse_fallback);
            } else {
                r.queue.extend(action.actions.iter().copied());
            }
            info.action_text = action.text;
            let env_step = r.rollout.record.steps.len();
            r.rollout.decisions.push(StepDecision {
                env_step,
                draft_entropy: entropies[k],
                final_entropy,
                index: dec.index,
                p_final: dec.p_final,
            });
            r.pending = Some(info);
        }
        Ok(())
    }

    /// One env step per running episode (one queued primitive); returns the slots whose
    /// episode ended.
    fn step_envs<M, E>(
        &self,
        model: &mut M,
        running: &mut [Option<Running<E>>],
    ) -> Result<Vec<usize>>
    where
        M: NavModel,
        E: NavEnv<Obs = M::Obs>,
    {
        let mut ended = Vec::new();
        for (i, slot) in running.iter_mut().enumerate() {
            let Some(r) = slot.as_mut() else {
                continue;
            };
            let Some(action) = r.queue.pop_front() else {
                continue;
            };
            let (o, done) = r.env.step(action)?;
            r.obs = o;
            let pose = r.env.pose();
            let distance = r.env.distance_to_goal();
            let mut step = StepRecord {
                position: pose.position,
                heading: pose.heading,
                stop: action == Action::Stop,
                action: Some(action.id()),
                distance_to_goal: Some(distance),
                ..StepRecord::default()
            };
            let mut reasoning_tokens = 0;
            if let Some(info) = r.pending.take() {
                let rec = &mut r.rollout.record;
                step.entropy = Some(info.entropy.value);
                if !info.entropy.exact {
                    step.entropy_upper = Some(info.entropy.upper);
                    step.missing_mass = Some(info.entropy.max_missing_mass);
                }
                step.mode = self.modes.mode_at(info.mode_index);
                step.reasoning_tokens = info.reasoning_tokens;
                step.reasoning_text = info.reasoning_text;
                step.action_tokens = info.action_tokens;
                step.action_text = Some(info.action_text);
                step.model_ms = info.model_ms;
                if let Some(m) = step.mode {
                    *rec.reasoning_calls.entry(m).or_insert(0) += 1;
                }
                rec.reasoning_tokens += info.reasoning_tokens as u64;
                rec.action_tokens += info.action_tokens as u64;
                reasoning_tokens = info.reasoning_tokens;
            }
            r.rollout.record.steps.push(step);
            r.rollout.outcome.steps.push(RewardStep {
                distance_after: distance,
                reasoning_tokens,
            });
            if done || r.env.stop_called() || r.env.steps_taken() >= self.cfg.max_steps {
                r.queue.clear();
                r.rollout.outcome.success = r.env.stop_called() && distance < self.success_distance;
                r.rollout.record.wall_ms = r.clock.elapsed().as_secs_f64() * 1e3;
                ended.push(i);
            }
        }
        // The episodes whose next step drains the queue without a model call (an ended
        // episode's queue is cleared): the model still sees their frames (they belong to
        // the episodes' video history).
        let observed: Vec<ActRequest<'_, M::Obs>> = running
            .iter()
            .enumerate()
            .filter_map(|(i, r)| r.as_ref().map(|r| (i, r)))
            .filter(|(_, r)| !r.queue.is_empty())
            .map(|(i, r)| ActRequest {
                slot: i,
                obs: &r.obs,
            })
            .collect();
        if !observed.is_empty() {
            model.observe_all(&observed)?;
        }
        Ok(ended)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_depend_on_every_part() {
        let a = rollout_seed(1, "ep1", 0);
        assert_eq!(a, rollout_seed(1, "ep1", 0));
        assert_ne!(a, rollout_seed(2, "ep1", 0));
        assert_ne!(a, rollout_seed(1, "ep2", 0));
        assert_ne!(a, rollout_seed(1, "ep1", 1));
    }
}
