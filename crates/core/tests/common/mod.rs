//! A synthetic corridor navigation task for the core's tests, with a mock base model.
//!
//! The corridor has `length` cells; the goal is the last one (distance = cells left). On an
//! easy cell the right action is MOVE_FORWARD; at a junction it is TURN_LEFT or TURN_RIGHT
//! (fixed per episode); at the goal it is STOP. A right action advances one cell, a wrong
//! one sends the agent back one cell (STOP anywhere ends the episode).
//!
//! The mock model is confident and right on easy cells (p = 0.97, entropy ~0.17 nats). At a
//! junction it is unsure (left 0.40, right 0.40, stop 0.12, forward 0.08; ~1.19 nats) unless
//! a reasoning text produced at this very cell is in its context, in which case it is
//! confident and right. A reasoning call costs `reason_tokens` tokens; it is useless on easy
//! cells. So reasoning pays off only at high-entropy steps.
#![allow(dead_code)]

use adanav::{
    ActOutput, ActRequest, EnvSource, EpisodeStart, FeatureDims, NavEnv, NavModel, ReasonOutput,
    ReasonRequest, Result, TokenDistributions,
};
use adanav_sim::{Action, Pose};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What the mock model observes.
#[derive(Debug, Clone, Copy)]
pub struct CorridorObs {
    pub x: u32,
    pub length: u32,
    pub correct: Action,
    pub junction: bool,
}

/// One corridor episode.
#[derive(Debug, Clone)]
pub struct Corridor {
    pub id: String,
    pub length: u32,
    /// The right action at each cell 0..length (the goal's is STOP).
    pub correct: Vec<Action>,
    pub x: u32,
    pub steps: u32,
    pub max_steps: u32,
    pub stopped: bool,
}

impl Corridor {
    fn obs(&self) -> CorridorObs {
        let correct = self.correct[self.x as usize];
        CorridorObs {
            x: self.x,
            length: self.length,
            correct,
            junction: matches!(correct, Action::TurnLeft | Action::TurnRight),
        }
    }
}

impl NavEnv for Corridor {
    type Obs = CorridorObs;
    fn episode_id(&self) -> &str {
        &self.id
    }
    fn instruction(&self) -> &str {
        "walk down the corridor and take the right turns"
    }
    fn reset(&mut self) -> Result<CorridorObs> {
        self.x = 0;
        self.steps = 0;
        self.stopped = false;
        Ok(self.obs())
    }
    fn step(&mut self, action: Action) -> Result<(CorridorObs, bool)> {
        self.steps += 1;
        if action == Action::Stop {
            self.stopped = true;
        } else if action == self.correct[self.x as usize] {
            self.x += 1;
        } else {
            self.x = self.x.saturating_sub(1);
        }
        let done = self.stopped || self.steps >= self.max_steps;
        Ok((self.obs(), done))
    }
    fn distance_to_goal(&self) -> f64 {
        (self.length - self.x) as f64
    }
    fn pose(&self) -> Pose {
        Pose {
            position: [0.0, 0.0, -(self.x as f64)],
            heading: 0.0,
        }
    }
    fn stop_called(&self) -> bool {
        self.stopped
    }
    fn steps_taken(&self) -> u32 {
        self.steps
    }
}

/// A set of corridor episodes with `junctions` random junction cells each.
#[derive(Debug, Clone)]
pub struct CorridorSet {
    pub episodes: usize,
    pub length: u32,
    pub junctions: usize,
    pub max_steps: u32,
    pub seed: u64,
    pub prefix: &'static str,
}

impl EnvSource for CorridorSet {
    type Env = Corridor;
    fn len(&self) -> usize {
        self.episodes
    }
    fn make(&self, index: usize) -> Result<Corridor> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed.wrapping_mul(1_000_003) + index as u64);
        let mut correct = vec![Action::MoveForward; self.length as usize + 1];
        correct[self.length as usize] = Action::Stop;
        let mut placed = 0;
        while placed < self.junctions {
            let c = rng.random_range(1..self.length as usize);
            if correct[c] == Action::MoveForward {
                correct[c] = if rng.random::<bool>() {
                    Action::TurnLeft
                } else {
                    Action::TurnRight
                };
                placed += 1;
            }
        }
        Ok(Corridor {
            id: format!("{}{index}", self.prefix),
            length: self.length,
            correct,
            x: 0,
            steps: 0,
            max_steps: self.max_steps,
            stopped: false,
        })
    }
}

struct Slot {
    rng: ChaCha8Rng,
    seed: u64,
    last_x: u32,
    reasoned_at: Option<u32>,
    /// Draft acts per cell so far (keyed sampling).
    visits: std::collections::HashMap<u32, u32>,
    /// The last call was `reason` (the next act re-decides the same draw).
    just_reasoned: bool,
}

/// The mock base model.
pub struct MockModel {
    slots: Vec<Slot>,
    pub reason_tokens: u32,
    /// Draw each act's randomness from (seed, cell, visit of the cell) instead of one
    /// stream, so that a reasoning call does not shift every later draw: a replay that
    /// flips one decision then differs from its original only through what the decision
    /// changed, as with a greedy model.
    pub keyed: bool,
    pub act_calls: usize,
    pub reason_calls: usize,
}

impl MockModel {
    pub fn new(reason_tokens: u32) -> Self {
        MockModel {
            slots: Vec::new(),
            reason_tokens,
            keyed: false,
            act_calls: 0,
            reason_calls: 0,
        }
    }
}

const ACTIONS: [Action; 4] = Action::ALL;

impl NavModel for MockModel {
    type Obs = CorridorObs;

    fn feature_dims(&self) -> FeatureDims {
        FeatureDims { obs: 1, instr: 1 }
    }

    fn begin(&mut self, slot: usize, e: &EpisodeStart) -> Result<()> {
        let fresh = Slot {
            rng: ChaCha8Rng::seed_from_u64(e.seed),
            seed: e.seed,
            last_x: 0,
            reasoned_at: None,
            visits: Default::default(),
            just_reasoned: false,
        };
        let used = self.slots.len();
        match self.slots.get_mut(slot) {
            Some(s) => *s = fresh,
            None if slot == used => self.slots.push(fresh),
            None => panic!("slot {slot} begun before slot {used}"),
        }
        Ok(())
    }

    fn act(&mut self, requests: &[ActRequest<'_, CorridorObs>]) -> Result<Vec<ActOutput>> {
        self.act_calls += requests.len();
        Ok(requests
            .iter()
            .map(|r| {
                let slot = &mut self.slots[r.slot];
                let o = r.obs;
                slot.last_x = o.x;
                let informed = slot.reasoned_at == Some(o.x);
                let probs: Vec<f64> = if o.junction && !informed {
                    let wrong = if o.correct == Action::TurnLeft {
                        Action::TurnRight
                    } else {
                        Action::TurnLeft
                    };
                    ACTIONS
                        .iter()
                        .map(|a| match a {
                            a if *a == o.correct || *a == wrong => 0.40,
                            Action::Stop => 0.12,
                            _ => 0.08,
                        })
                        .collect()
                } else {
                    ACTIONS
                        .iter()
                        .map(|a| if *a == o.correct { 0.97 } else { 0.01 })
                        .collect()
                };
                let u: f64 = if self.keyed {
                    let v = slot.visits.entry(o.x).or_insert(0);
                    if !slot.just_reasoned {
                        *v += 1;
                    }
                    let key = slot.seed ^ ((o.x as u64) << 32) ^ (*v as u64);
                    ChaCha8Rng::seed_from_u64(key).random()
                } else {
                    slot.rng.random()
                };
                slot.just_reasoned = false;
                let mut acc = 0.0;
                let mut action = ACTIONS[3];
                for (a, p) in ACTIONS.iter().zip(&probs) {
                    acc += p;
                    if u < acc {
                        action = *a;
                        break;
                    }
                }
                ActOutput {
                    text: format!("{action:?}"),
                    actions: vec![action],
                    distributions: TokenDistributions::FullProbs(vec![probs
                        .iter()
                        .map(|p| *p as f32)
                        .collect()]),
                    obs_features: vec![o.x as f32 / o.length as f32],
                    instr_features: vec![1.0],
                    tokens: 1,
                    wall_ms: 0.0,
                }
            })
            .collect())
    }

    fn reason(&mut self, requests: &[ReasonRequest]) -> Result<Vec<ReasonOutput>> {
        self.reason_calls += requests.len();
        Ok(requests
            .iter()
            .map(|r| {
                let slot = &mut self.slots[r.slot];
                slot.reasoned_at = Some(slot.last_x);
                slot.just_reasoned = true;
                ReasonOutput {
                    text: format!(
                        "{}: the way on from cell {} is clear",
                        r.mode.name(),
                        slot.last_x
                    ),
                    tokens: self.reason_tokens,
                    wall_ms: 0.0,
                }
            })
            .collect())
    }

    fn end(&mut self, _slots: &[usize]) -> Result<()> {
        Ok(())
    }
}

/// Where rollouts reasoned, by the draft entropy of each decision: (rate at high-entropy
/// decisions (> 0.6 nats: the junctions), their count, rate elsewhere, their count).
pub fn reasoning_rates(rollouts: &[adanav::Rollout]) -> (f64, usize, f64, usize) {
    let (mut hi, mut hi_reason, mut lo, mut lo_reason) = (0, 0, 0, 0);
    for r in rollouts {
        for d in &r.decisions {
            if d.draft_entropy.value > 0.6 {
                hi += 1;
                hi_reason += (d.index > 0) as usize;
            } else {
                lo += 1;
                lo_reason += (d.index > 0) as usize;
            }
        }
    }
    (
        hi_reason as f64 / hi.max(1) as f64,
        hi,
        lo_reason as f64 / lo.max(1) as f64,
        lo,
    )
}
