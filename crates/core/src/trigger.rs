//! Trigger policies for the ablations, all behind one interface so the same agent loop runs
//! them: `none`, `always`, fixed `interval` (every k decision steps, default 5), `random` at a
//! given (matched) rate, `prior_only` (lambda = 1, "w/o RL"), `learned_only` (lambda = 0,
//! "w/o HP") and the full `ada_nav` schedule (lambda from [`crate::schedule`]).
//!
//! Heuristic kinds (always / interval / random) pick the mode uniformly over the enabled
//! modes with the episode RNG; with a single enabled mode that is the mode. The
//! lambda-based kinds build p_final (Eq. 9) and select by argmax or sampling.

use adanav_sim::hash::splitmix64;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::{PriorConfig, Selection, TriggerConfig, TriggerKind};
use crate::error::{CoreError, Result};
use crate::history::EntropyHistory;
use crate::prior::prior_probs;
use crate::schedule::{fuse, select};

/// The trigger's random stream of the rollout with seed `rollout_seed` (heuristic mode
/// picks, random triggers, sampled selection).
pub fn decision_rng(rollout_seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(splitmix64(rollout_seed ^ 0xa6e7_0000_0000_0001))
}

/// What the trigger keeps of one episode: the entropy history (the UAR block's history
/// features), its random stream and the decisions taken. One decision step is
/// [`TriggerState::observe_draft`], the UAR block's pi_sel when the trigger needs it, then
/// [`TriggerState::decide`]: the agent loop runs it for every episode of a batch, and a
/// step-by-step trigger outside the loop (Python's) runs the same code, so both decide alike.
#[derive(Debug, Clone)]
pub struct TriggerState {
    hist: EntropyHistory,
    rng: ChaCha8Rng,
    steps: u32,
}

impl TriggerState {
    /// The state at an episode's start: `hist` fresh for its instruction, the random stream
    /// of the rollout with seed `rollout_seed`.
    pub fn new(hist: EntropyHistory, rollout_seed: u64) -> TriggerState {
        TriggerState {
            hist,
            rng: decision_rng(rollout_seed),
            steps: 0,
        }
    }

    /// Decisions taken so far.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// The entropy history.
    pub fn history(&self) -> &EntropyHistory {
        &self.hist
    }

    /// An executed primitive (progress features count the forward ones).
    pub fn note_primitive(&mut self, forward: bool) {
        self.hist.note_primitive(forward);
    }

    /// A decision's draft: its action entropy (nats) and whether its first primitive is
    /// STOP. Returns the history features the UAR block reads at this decision.
    pub fn observe_draft(&mut self, entropy: f64, draft_stop: bool) -> Vec<f32> {
        self.hist.push(entropy);
        self.hist.set_draft_stop(draft_stop);
        self.hist.features()
    }

    /// The trigger's decision after [`TriggerState::observe_draft`], with the block's
    /// pi_sel when the trigger needs one. `forced` (a replay's script) replaces the outcome
    /// after the trigger drew, so its random stream stays in step with the original
    /// rollout's. The decision is recorded in the history.
    pub fn decide(
        &mut self,
        trigger: &Trigger,
        pi_sel: Option<&[f64]>,
        prior: &PriorConfig,
        num_outputs: usize,
        forced: Option<usize>,
    ) -> Result<Decision> {
        let mut dec = trigger.decide(
            self.steps,
            &self.hist,
            pi_sel,
            prior,
            num_outputs,
            &mut self.rng,
        )?;
        if let Some(forced) = forced {
            if forced >= num_outputs {
                return Err(CoreError::config(
                    "script",
                    format!("forced output {forced} at a block with {num_outputs} outputs"),
                ));
            }
            dec.index = forced;
        }
        self.hist.record_decision(dec.index);
        self.steps += 1;
        Ok(dec)
    }
}

/// A trigger decision for one step.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// Output index: 0 no reasoning, k the k-th enabled mode.
    pub index: usize,
    /// p_final for the lambda-based kinds (None for heuristics).
    pub p_final: Option<Vec<f64>>,
    /// p_prior for the lambda-based kinds.
    pub prior: Option<Vec<f64>>,
}

impl Decision {
    /// ln p_final(index), when p_final exists.
    pub fn log_prob(&self) -> Option<f64> {
        self.p_final.as_ref().map(|p| p[self.index].ln())
    }
}

/// A configured trigger policy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trigger {
    /// The policy.
    pub kind: TriggerKind,
    /// Interval of `interval`, decision steps.
    pub interval: u32,
    /// Rate of `random`.
    pub random_rate: f64,
    /// lambda of `ada_nav` (ignored by the other kinds).
    pub lambda: f64,
    /// How p_final becomes an index.
    pub selection: Selection,
    /// An operating point at a calls budget (not the paper's argmax): reason exactly when
    /// p_final's reasoning mass `1 - p_final(none)` reaches this threshold, in the most
    /// probable mode; `None` selects by `selection`. A threshold chosen on a calibration
    /// split so that the trigger reasons b times per episode is the block at budget b.
    pub threshold: Option<f64>,
}

impl Trigger {
    /// A trigger from config; `lambda` is what `ada_nav` uses (after training: the
    /// schedule's final value).
    pub fn from_config(cfg: &TriggerConfig, lambda: f64) -> Result<Self> {
        if cfg.kind == TriggerKind::Interval && cfg.interval == 0 {
            return Err(CoreError::config(
                "trigger.interval",
                "must be at least 1 step",
            ));
        }
        if !(0.0..=1.0).contains(&cfg.random_rate) {
            return Err(CoreError::config(
                "trigger.random_rate",
                "must lie in [0, 1]",
            ));
        }
        Ok(Trigger {
            kind: cfg.kind,
            interval: cfg.interval,
            random_rate: cfg.random_rate,
            lambda,
            selection: cfg.selection,
            threshold: None,
        })
    }

    /// The trigger of a training rollout: p_final is sampled (Algorithm 1).
    pub fn training(kind: TriggerKind, lambda: f64) -> Self {
        Trigger {
            kind,
            interval: 1,
            random_rate: 0.0,
            lambda,
            selection: Selection::Sample,
            threshold: None,
        }
    }

    /// This trigger at a budget threshold on the reasoning mass (see [`Trigger::threshold`]).
    pub fn with_threshold(self, threshold: Option<f64>) -> Self {
        Trigger { threshold, ..self }
    }

    /// lambda of the lambda-based kinds, `None` for heuristics.
    pub fn effective_lambda(&self) -> Option<f64> {
        match self.kind {
            TriggerKind::PriorOnly => Some(1.0),
            TriggerKind::LearnedOnly => Some(0.0),
            TriggerKind::AdaNav => Some(self.lambda.clamp(0.0, 1.0)),
            TriggerKind::None
            | TriggerKind::Always
            | TriggerKind::Interval
            | TriggerKind::Random => None,
        }
    }

    /// Whether decisions need pi_sel from the UAR block (lambda < 1).
    pub fn needs_uar(&self) -> bool {
        self.effective_lambda().is_some_and(|l| l < 1.0)
    }

    /// Decides for one step. `decision_step` counts this episode's model decisions from 0;
    /// `pi_sel` must be given when [`Trigger::needs_uar`].
    pub fn decide<R: Rng>(
        &self,
        decision_step: u32,
        history: &EntropyHistory,
        pi_sel: Option<&[f64]>,
        prior: &PriorConfig,
        num_outputs: usize,
        rng: &mut R,
    ) -> Result<Decision> {
        let n_modes = num_outputs.saturating_sub(1).max(1);
        let heuristic = |reason: bool, rng: &mut R| Decision {
            index: if reason {
                1 + rng.random_range(0..n_modes)
            } else {
                0
            },
            p_final: None,
            prior: None,
        };
        match self.kind {
            TriggerKind::None => Ok(heuristic(false, rng)),
            TriggerKind::Always => Ok(heuristic(true, rng)),
            TriggerKind::Interval => Ok(heuristic(
                decision_step.checked_rem(self.interval) == Some(0),
                rng,
            )),
            TriggerKind::Random => {
                let reason = rng.random::<f64>() < self.random_rate;
                Ok(heuristic(reason, rng))
            }
            TriggerKind::PriorOnly | TriggerKind::LearnedOnly | TriggerKind::AdaNav => {
                let lambda = self.effective_lambda().unwrap_or(1.0);
                let p_prior = prior_probs(prior, history.mean(), num_outputs);
                let p_final = if lambda >= 1.0 {
                    p_prior.clone()
                } else {
                    let pi = pi_sel.ok_or_else(|| {
                        CoreError::config(
                            "trigger.kind",
                            "this trigger needs a UAR block (train one or load its weights)",
                        )
                    })?;
                    fuse(&p_prior, pi, lambda)
                };
                let index = match self.threshold {
                    Some(t) => threshold_index(&p_final, t),
                    None => select(&p_final, self.selection, rng),
                };
                Ok(Decision {
                    index,
                    p_final: Some(p_final),
                    prior: Some(p_prior),
                })
            }
        }
    }
}

/// The output at threshold `t` on the reasoning mass: the most probable mode (ties to the
/// lowest) when `1 - p[0] >= t`, else 0.
pub fn threshold_index(p: &[f64], t: f64) -> usize {
    let mass: f64 = p.iter().skip(1).sum();
    if p.len() < 2 || mass < t {
        return 0;
    }
    let mut best = 1;
    for k in 2..p.len() {
        if p[k] > p[best] {
            best = k;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::history::HistoryConfig;
    use rand::SeedableRng;

    fn trig(kind: TriggerKind) -> Trigger {
        Trigger::from_config(
            &TriggerConfig {
                kind,
                interval: 3,
                random_rate: 0.25,
                ..TriggerConfig::default()
            },
            0.5,
        )
        .unwrap()
    }

    #[test]
    fn heuristics() {
        let h = EntropyHistory::new(HistoryConfig::default(), 4);
        let p = PriorConfig::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let idx = |t: Trigger, s: u32, rng: &mut rand_chacha::ChaCha8Rng| {
            t.decide(s, &h, None, &p, 4, rng).unwrap().index
        };
        assert_eq!(idx(trig(TriggerKind::None), 0, &mut rng), 0);
        assert!((1..4).contains(&idx(trig(TriggerKind::Always), 0, &mut rng)));
        let fired: Vec<bool> = (0..6)
            .map(|s| idx(trig(TriggerKind::Interval), s, &mut rng) > 0)
            .collect();
        assert_eq!(fired, vec![true, false, false, true, false, false]);
        let n = 20_000;
        let hits = (0..n)
            .filter(|_| idx(trig(TriggerKind::Random), 1, &mut rng) > 0)
            .count();
        assert!((hits as f64 / n as f64 - 0.25).abs() < 0.02);
        assert!(Trigger::from_config(
            &TriggerConfig {
                kind: TriggerKind::Interval,
                interval: 0,
                ..TriggerConfig::default()
            },
            0.0
        )
        .is_err());
    }

    #[test]
    fn lambda_kinds_fuse_prior_and_policy() {
        let mut h = EntropyHistory::new(HistoryConfig::default(), 2);
        h.push(1.0);
        let p = PriorConfig {
            tau0: 1.0,
            delta: 0.2,
            sigma: 0.15,
            centre_offset: 0.0,
            ..PriorConfig::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        // H_score = 1.0: prior weights [1, e^-1.3333 = 0.263597] -> [0.791391, 0.208609].
        let pi = [0.1, 0.9];
        let d = trig(TriggerKind::PriorOnly)
            .decide(0, &h, None, &p, 2, &mut rng)
            .unwrap();
        assert!((d.p_final.unwrap()[0] - 0.791391).abs() < 1e-5);
        assert_eq!(d.index, 0);
        let d = trig(TriggerKind::LearnedOnly)
            .decide(0, &h, Some(&pi), &p, 2, &mut rng)
            .unwrap();
        assert_eq!(d.p_final.clone().unwrap(), vec![0.1, 0.9]);
        assert_eq!(d.index, 1);
        assert!((d.log_prob().unwrap() - 0.9f64.ln()).abs() < 1e-12);
        // AdaNav lambda 0.5: [0.5*0.791391 + 0.05, 0.5*0.208609 + 0.45] = [0.445696, 0.554304].
        let d = trig(TriggerKind::AdaNav)
            .decide(0, &h, Some(&pi), &p, 2, &mut rng)
            .unwrap();
        assert!((d.p_final.unwrap()[1] - 0.554304).abs() < 1e-5);
        assert!(trig(TriggerKind::AdaNav).needs_uar());
        assert!(!trig(TriggerKind::PriorOnly).needs_uar());
        assert!(trig(TriggerKind::LearnedOnly)
            .decide(0, &h, None, &p, 2, &mut rng)
            .is_err());
    }
}
