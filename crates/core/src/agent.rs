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

use adanav_eval::{EpisodeRecord, ReasoningMode, StepRecord};
use adanav_sim::{Action, Pose};
use serde::{Deserialize, Serialize};

use crate::config::{AgentConfig, PriorConfig};
use crate::entropy::{action_entropy, ActionEntropy};
use crate::env::NavEnv;
use crate::error::{CoreError, Result};
use crate::history::EntropyHistory;
use crate::mode::ModeSet;
use crate::model::{ActOutput, ActRequest, EpisodeStart, NavModel, ReasonRequest};
use crate::reward::{RewardStep, RolloutOutcome};
use adanav_sim::hash::{fnv1a64, splitmix64, GOLDEN};

use crate::trigger::{Trigger, TriggerState};
use crate::uar::{UarBlock, UarInput};

/// The seed of one rollout: a hash of (root seed, episode id, rollout index).
pub fn rollout_seed(root: u64, episode_id: &str, rollout_index: u64) -> u64 {
    // FNV-1a of the id, then splitmix64 mixing with the other two parts.
    let h = fnv1a64(episode_id.as_bytes());
    splitmix64(splitmix64(root ^ splitmix64(h)) ^ rollout_index.wrapping_mul(GOLDEN))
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

/// What the agent loop needs besides the model and the envs, owned: evaluation, serving and
/// training build this one type (a UAR block's clone shares its weights' storage, so the
/// agent of a training iteration sees the block being trained).
#[derive(Debug, Clone)]
pub struct Agent {
    /// Enabled modes.
    pub modes: ModeSet,
    /// The UAR block (needed when the trigger uses pi_sel).
    pub uar: Option<UarBlock>,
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
    /// Replays: rollouts whose first decisions are forced ([`Script`], by rollout index);
    /// `None` for ordinary rollouts.
    pub scripts: Option<Scripts>,
}

/// A replayed rollout (Heuristic-to-RL's branch credit, [`crate::train`]): it takes the
/// random streams of rollout `seed_of` and the output indices `forced` at its first
/// decisions, after which the trigger decides as usual. The model and the simulator are
/// deterministic given the seed, so the forced prefix retraces the original rollout and a
/// flipped last entry branches it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Script {
    /// The rollout index whose seed the replay takes.
    pub seed_of: u64,
    /// Output indices of the first `forced.len()` decisions.
    pub forced: Vec<usize>,
    /// The output index of every later decision (`Some(0)`: never reason again); `None`
    /// lets the trigger decide.
    pub after: Option<usize>,
}

/// Scripts by the rollout index of the replay.
pub type Scripts = std::collections::BTreeMap<u64, Script>;

/// One model decision as the env step that executes its first primitive records it: the
/// draft's action entropy (the value the trigger decided on), the chosen mode, the
/// reasoning text, the chosen action text and its primitives. A server hands it to the robot
/// with that primitive; [`push_step`] writes it into a record.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelCall {
    /// Entropy of the draft action.
    pub entropy: ActionEntropy,
    /// The reasoning mode, when the step reasoned.
    pub mode: Option<ReasoningMode>,
    /// Tokens of the reasoning text.
    pub reasoning_tokens: u32,
    /// The reasoning text, when the step reasoned.
    pub reasoning_text: Option<String>,
    /// Tokens of the action calls (draft and, after reasoning, the final one).
    pub action_tokens: u32,
    /// The chosen action text.
    pub action_text: String,
    /// The primitives the decision queued, in execution order.
    pub primitives: Vec<Action>,
    /// Whether the action text parsed to nothing and the fallback primitive was queued.
    pub fallback: bool,
    /// Model time of the decision, milliseconds.
    pub model_ms: f64,
}

/// Appends the step record of one executed primitive (`call`: the decision whose first
/// primitive it is) to `record`, with the episode totals. The one place a record is
/// written from a decision, for the in-process loop and for robots driven over a server.
pub fn push_step(
    record: &mut EpisodeRecord,
    action: Action,
    call: Option<&ModelCall>,
    pose: Pose,
    distance: f64,
) {
    let mut step = StepRecord {
        position: pose.position,
        heading: pose.heading,
        stop: action == Action::Stop,
        action: Some(action.id()),
        distance_to_goal: Some(distance),
        ..StepRecord::default()
    };
    if let Some(info) = call {
        step.entropy = Some(info.entropy.value);
        if !info.entropy.exact {
            step.entropy_upper = Some(info.entropy.upper);
            step.missing_mass = Some(info.entropy.max_missing_mass);
        }
        step.mode = info.mode;
        step.reasoning_tokens = info.reasoning_tokens;
        step.reasoning_text = info.reasoning_text.clone();
        step.action_tokens = info.action_tokens;
        step.action_text = Some(info.action_text.clone());
        step.model_ms = info.model_ms;
        if let Some(m) = step.mode {
            *record.reasoning_calls.entry(m).or_insert(0) += 1;
        }
        if info.fallback {
            record.parse_failures += 1;
        }
        record.reasoning_tokens += info.reasoning_tokens as u64;
        record.action_tokens += info.action_tokens as u64;
    }
    record.steps.push(step);
}

fn check_len(call: &'static str, got: usize, want: usize) -> Result<()> {
    if got == want {
        Ok(())
    } else {
        Err(CoreError::Model {
            call,
            episode_id: String::new(),
            problem: format!("returned {got} outputs for {want} requests"),
            source: None,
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

/// The agent's state of one episode, whoever executes its primitives: the rollout so far,
/// the entropy history, the trigger's random stream, the queue of primitives of the last
/// action text and the decision the next executed primitive belongs to. [`Agent::run_stream`]
/// pairs one with each env it drives; a navigation server keeps one per robot session and
/// feeds it the frames the robot posts, so both run the same decision code.
#[derive(Debug)]
pub struct AgentEpisode {
    rollout: Rollout,
    /// The agent's own random stream, distinct from the seed the model samples with.
    /// The trigger's history, random stream (distinct from the seed the model samples
    /// with) and decision count.
    trigger: TriggerState,
    /// Primitives of the last action text still to execute.
    queue: VecDeque<Action>,
    /// The model call to write into the next env step's record.
    pending: Option<ModelCall>,
    /// A replay's script (forced outputs), `None` for an ordinary rollout.
    script: Option<Script>,
    clock: Instant,
}

impl AgentEpisode {
    /// Whether the next observation goes to the model for a decision (the queue of the last
    /// action text is empty); otherwise it only enters the model's frame history
    /// ([`NavModel::observe`]) and the next queued primitive is executed.
    pub fn needs_decision(&self) -> bool {
        self.queue.is_empty()
    }

    /// Primitives still queued.
    pub fn queued(&self) -> usize {
        self.queue.len()
    }

    /// Decision steps taken.
    pub fn decision_steps(&self) -> u32 {
        self.trigger.steps()
    }

    /// The rollout so far.
    pub fn rollout(&self) -> &Rollout {
        &self.rollout
    }

    /// The rollout, ending the episode.
    pub fn into_rollout(self) -> Rollout {
        self.rollout
    }

    /// The primitive to execute next and, on the first primitive of a decision, that
    /// decision; `None` when nothing is queued (a decision is due).
    pub fn next_primitive(&mut self) -> Option<(Action, Option<ModelCall>)> {
        let action = self.queue.pop_front()?;
        Some((action, self.pending.take()))
    }

    /// Records an executed primitive (what [`AgentEpisode::next_primitive`] returned) with
    /// the agent's pose and goal distance after it.
    pub fn record_step(
        &mut self,
        action: Action,
        call: Option<&ModelCall>,
        pose: Pose,
        distance: f64,
    ) {
        push_step(&mut self.rollout.record, action, call, pose, distance);
        self.trigger.note_primitive(action == Action::MoveForward);
        self.rollout.outcome.steps.push(RewardStep {
            distance_after: distance,
            reasoning_tokens: call.map_or(0, |c| c.reasoning_tokens),
        });
    }

    /// What a decision changes in this state, to [`AgentEpisode::rewind`] a decision whose
    /// batched model call failed (a server then retries the episodes the failure was not
    /// about; the model's own slot context is the model's business).
    pub fn mark(&self) -> DecisionMark {
        DecisionMark {
            trigger: self.trigger.clone(),
            samples: self.rollout.samples.len(),
            decisions: self.rollout.decisions.len(),
        }
    }

    /// Undoes what happened since `mark` (a failed [`Agent::decide`] leaves the queue alone).
    pub fn rewind(&mut self, mark: DecisionMark) {
        self.trigger = mark.trigger;
        self.rollout.samples.truncate(mark.samples);
        self.rollout.decisions.truncate(mark.decisions);
    }

    /// Ends the episode after its last recorded step: drops what is queued, sets the
    /// outcome and the wall time.
    pub fn finish(&mut self, success: bool) {
        self.queue.clear();
        self.pending = None;
        self.rollout.outcome.success = success;
        self.rollout.record.wall_ms = self.clock.elapsed().as_secs_f64() * 1e3;
    }
}

/// See [`AgentEpisode::mark`].
#[derive(Debug, Clone)]
pub struct DecisionMark {
    trigger: TriggerState,
    samples: usize,
    decisions: usize,
}

/// An episode due for a decision in [`Agent::decide`]: its model slot, its state and its
/// current observation.
#[derive(Debug)]
pub struct Deciding<'a, O> {
    /// The model slot.
    pub slot: usize,
    /// The episode's agent state (its queue must be empty).
    pub episode: &'a mut AgentEpisode,
    /// The current observation.
    pub obs: &'a O,
}

/// One episode running in a slot of [`Agent::run_stream`].
struct Running<E: NavEnv> {
    /// Position of the episode in the input order.
    input: usize,
    env: E,
    obs: E::Obs,
    episode: AgentEpisode,
}

fn act_requests<'a, O>(items: &'a [Deciding<'_, O>], which: &[usize]) -> Vec<ActRequest<'a, O>> {
    which
        .iter()
        .map(|&k| ActRequest {
            slot: items[k].slot,
            obs: items[k].obs,
        })
        .collect()
}

impl Agent {
    /// Checks that the trigger has what it needs (a UAR block for the lambda-based ones).
    pub fn check(&self) -> Result<()> {
        if self.trigger.needs_uar() && self.uar.is_none() {
            return Err(CoreError::config(
                "trigger.kind",
                "this trigger needs a UAR block (train one or load its weights)",
            ));
        }
        Ok(())
    }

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
                r.ok_or_else(|| CoreError::invariant(format!("agent: episode {i} never ended")))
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
        self.check()?;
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
            let mut due: Vec<Deciding<'_, E::Obs>> = running
                .iter_mut()
                .enumerate()
                .filter_map(|(slot, r)| {
                    let r = r.as_mut()?;
                    r.episode.needs_decision().then_some(Deciding {
                        slot,
                        episode: &mut r.episode,
                        obs: &r.obs,
                    })
                })
                .collect();
            self.decide(model, &mut due)?;
            drop(due);
            stats.rounds += 1;
            stats.env_steps += running.iter().filter(|r| r.is_some()).count() as u64;
            let ended = self.step_envs(model, &mut running)?;
            if ended.is_empty() {
                continue;
            }
            model.end(&ended)?;
            for slot in ended {
                if let Some(r) = running[slot].take() {
                    on_done(r.input, r.episode.into_rollout())?;
                }
                if let Some((input, env)) = feed.next() {
                    running[slot] = Some(self.start(model, slot, input, env?)?);
                }
            }
        }
        Ok(stats)
    }

    /// Starts an episode in `slot`: the model's context, the rollout's seed and an empty
    /// record (`episode_id`, `scene_id`; the caller sets the start pose when it knows it).
    pub fn begin_episode<M: NavModel>(
        &self,
        model: &mut M,
        slot: usize,
        start: EpisodeStart,
        scene_id: &str,
        rollout_index: u64,
    ) -> Result<AgentEpisode> {
        let script = self.scripts.as_ref().and_then(|s| s.get(&rollout_index));
        let seed_index = script.map_or(rollout_index, |s| s.seed_of);
        let seed = rollout_seed(self.seed, &start.episode_id, seed_index);
        let hist = EntropyHistory::for_instruction(
            self.cfg.history,
            self.modes.num_outputs(),
            &start.instruction,
        );
        let start = EpisodeStart { seed, ..start };
        model.begin(slot, &start)?;
        Ok(AgentEpisode {
            rollout: Rollout {
                record: EpisodeRecord {
                    episode_id: start.episode_id,
                    scene_id: scene_id.to_string(),
                    ..EpisodeRecord::default()
                },
                outcome: RolloutOutcome {
                    initial_distance: f64::INFINITY,
                    steps: Vec::new(),
                    success: false,
                },
                decisions: Vec::new(),
                samples: Vec::new(),
                seed,
            },
            trigger: TriggerState::new(hist, seed),
            queue: VecDeque::new(),
            pending: None,
            script: script.cloned(),
            clock: Instant::now(),
        })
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
        let start = EpisodeStart {
            episode_id: env.episode_id().to_string(),
            instruction: env.instruction().to_string(),
            seed: 0,
        };
        let mut episode = self.begin_episode(model, slot, start, env.scene_id(), rollout_index)?;
        episode.clock = Instant::now();
        let obs = env.reset()?;
        let pose = env.pose();
        episode.rollout.record.start_position = pose.position;
        episode.rollout.record.start_heading = pose.heading;
        episode.rollout.outcome.initial_distance = env.distance_to_goal();
        Ok(Running {
            input,
            env,
            obs,
            episode,
        })
    }

    /// Model decisions for episodes whose queue ran dry: draft, UAR and trigger, reasoning
    /// and the reasoning-conditioned action, then the chosen text's primitives queued (the
    /// decision goes with the first of them, [`AgentEpisode::next_primitive`]). One batched
    /// call of each kind for all of `due`.
    pub fn decide<M: NavModel>(
        &self,
        model: &mut M,
        due: &mut [Deciding<'_, M::Obs>],
    ) -> Result<()> {
        let n_out = self.modes.num_outputs();
        let lambda = self.trigger.effective_lambda().unwrap_or(1.0);
        if due.is_empty() {
            return Ok(());
        }
        let all: Vec<usize> = (0..due.len()).collect();
        let drafts = model.act(&act_requests(due, &all))?;
        check_len("act", drafts.len(), due.len())?;
        let mut feats = Vec::with_capacity(due.len());
        let mut entropies = Vec::with_capacity(due.len());
        for (item, d) in due.iter_mut().zip(&drafts) {
            let h = action_entropy(&d.distributions, self.cfg.entropy_bound);
            let r = &mut *item.episode;
            feats.push(
                r.trigger
                    .observe_draft(h.value, d.actions.first() == Some(&Action::Stop)),
            );
            entropies.push(h);
        }
        let pi_sel = match (self.trigger.needs_uar(), &self.uar) {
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
        let mut reasoners: Vec<(usize, usize)> = Vec::new(); // (position in due, mode index)
        let mut chosen = Vec::with_capacity(due.len());
        for (k, item) in due.iter_mut().enumerate() {
            let pi = pi_sel.as_ref().map(|p| p[k].as_slice());
            let r = &mut *item.episode;
            // A replay's forced prefix replaces only the outcome (see TriggerState::decide).
            let forced = r.script.as_ref().and_then(|s| {
                s.forced
                    .get(r.trigger.steps() as usize)
                    .copied()
                    .or(s.after)
            });
            let dec = r
                .trigger
                .decide(&self.trigger, pi, &self.prior, n_out, forced)?;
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
            (0..due.len()).map(|_| None).collect();
        let mut reasons = Vec::new();
        if !reasoners.is_empty() {
            let rreqs: Vec<ReasonRequest> = reasoners
                .iter()
                .map(|&(k, m)| {
                    let mode = self.modes.mode_at(m).ok_or_else(|| {
                        CoreError::invariant(format!("modes: no mode at output {m}"))
                    })?;
                    Ok(ReasonRequest {
                        slot: due[k].slot,
                        mode,
                    })
                })
                .collect::<Result<_>>()?;
            reasons = model.reason(&rreqs)?;
            check_len("reason", reasons.len(), rreqs.len())?;
            let again: Vec<usize> = reasoners.iter().map(|&(k, _)| k).collect();
            let acts = model.act(&act_requests(due, &again))?;
            check_len("act", acts.len(), reasoners.len())?;
            for (&(k, _), a) in reasoners.iter().zip(acts) {
                let h = action_entropy(&a.distributions, self.cfg.entropy_bound);
                finals[k] = Some((a, h));
            }
        }
        let mut reason_iter = reasoners.iter().map(|r| r.0).zip(reasons);
        let mut next_reason = reason_iter.next();
        for (k, (draft, dec)) in drafts.into_iter().zip(chosen).enumerate() {
            let r = &mut *due[k].episode;
            let mut info = ModelCall {
                entropy: entropies[k],
                mode: self.modes.mode_at(dec.index),
                reasoning_tokens: 0,
                reasoning_text: None,
                action_tokens: draft.tokens,
                action_text: String::new(),
                primitives: Vec::new(),
                fallback: false,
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
                info.fallback = true;
                info.primitives.push(self.cfg.parse_fallback);
            } else {
                info.primitives.extend(action.actions.iter().copied());
            }
            r.queue.extend(info.primitives.iter().copied());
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
            let Some((action, call)) = r.episode.next_primitive() else {
                continue;
            };
            let (o, done) = r.env.step(action)?;
            r.obs = o;
            let distance = r.env.distance_to_goal();
            r.episode
                .record_step(action, call.as_ref(), r.env.pose(), distance);
            if done || r.env.stop_called() || r.env.steps_taken() >= self.cfg.max_steps {
                r.episode
                    .finish(r.env.stop_called() && distance < self.success_distance);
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
            .filter(|(_, r)| !r.episode.needs_decision())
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
