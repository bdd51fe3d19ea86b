//! Rewards, returns and group advantages (AdaNav Eq. 10-12, Algorithm 1).
//!
//! - Progress (Eq. 10): `r_t = D(s_t) - D(s_{t+1})` per env step, D the geodesic distance to
//!   the goal. A step where either distance is not finite (unreachable) earns 0.
//! - Reasoning cost (Eq. 11): `c_rea(t) = clip((L_t - L_ref) / L_window, 0, 1)`, charged only
//!   at env steps where a reasoning call happened (a step without reasoning costs 0, the
//!   formula's `L_t = 0` case). `L_ref` is the paper's `L_shortest_success`: the smallest
//!   total reasoning length (tokens) among the group's successful rollouts. The paper leaves
//!   two choices open, both config: what `L_t` counts ([`LengthBasis`]: the rollout's
//!   cumulative reasoning tokens up to t, by default, or the call at t alone), and the
//!   reference when no rollout succeeded ([`NoSuccessRule`]: shortest among all rollouts by
//!   default, zero, or no cost). [`CostReference::Zero`] replaces the group reference by 0
//!   (an absolute budget; not the paper's).
//! - Return (Eq. 12): `R = sum_t beta^(t-1) (r_t - w c_rea(t))`, t counting env steps from 1,
//!   plus the optional success bonus added to the last step's reward (discounted with it)
//!   and, not the paper's, `call_cost` metres subtracted at every step that reasoned (a
//!   step with reasoning tokens).
//! - Group advantages: `A_g = (R_g - mean) / (std + eps)` within the G rollouts of one
//!   episode, std the population std; a group whose returns are all equal gets zeros.

use serde::{Deserialize, Serialize};

use crate::config::{CostReference, LengthBasis, NoSuccessRule, RewardConfig};

/// One env step as the reward sees it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RewardStep {
    /// Geodesic distance to the goal after the step, metres.
    pub distance_after: f64,
    /// Reasoning tokens decoded at this step (0 when it did not reason).
    pub reasoning_tokens: u32,
}

/// What a rollout contributes to the reward computation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RolloutOutcome {
    /// Geodesic distance to the goal at reset, metres.
    pub initial_distance: f64,
    /// One entry per env step.
    pub steps: Vec<RewardStep>,
    /// Whether the rollout succeeded (STOP within the success distance).
    pub success: bool,
}

impl RolloutOutcome {
    /// Total reasoning tokens of the rollout.
    pub fn total_reasoning_tokens(&self) -> u64 {
        self.steps.iter().map(|s| s.reasoning_tokens as u64).sum()
    }

    /// Progress rewards r_t, one per env step.
    pub fn progress_rewards(&self) -> Vec<f64> {
        let mut prev = self.initial_distance;
        self.steps
            .iter()
            .map(|s| {
                let r = if prev.is_finite() && s.distance_after.is_finite() {
                    prev - s.distance_after
                } else {
                    0.0
                };
                prev = s.distance_after;
                r
            })
            .collect()
    }
}

/// Eq. 11 for one step: `clip((l_t - l_ref) / l_window, 0, 1)`.
pub fn reasoning_cost(l_t: f64, l_ref: f64, l_window: f64) -> f64 {
    ((l_t - l_ref) / l_window).clamp(0.0, 1.0)
}

/// The group's reference length `L_shortest_success`, `None` when the group pays no cost.
pub fn reference_length(group: &[RolloutOutcome], rule: NoSuccessRule) -> Option<f64> {
    let shortest = |it: &mut dyn Iterator<Item = &RolloutOutcome>| {
        it.map(|o| o.total_reasoning_tokens())
            .min()
            .map(|l| l as f64)
    };
    if let Some(l) = shortest(&mut group.iter().filter(|o| o.success)) {
        return Some(l);
    }
    match rule {
        NoSuccessRule::ShortestAny => shortest(&mut group.iter()),
        NoSuccessRule::Zero => Some(0.0),
        NoSuccessRule::NoCost => None,
    }
}

/// `L_ref` of a group under `cfg`: [`reference_length`] for the paper's reference, 0 for
/// [`CostReference::Zero`]; `None` when the group pays no cost.
pub fn group_reference(group: &[RolloutOutcome], cfg: &RewardConfig) -> Option<f64> {
    match cfg.reference {
        CostReference::GroupShortestSuccess => reference_length(group, cfg.no_success),
        CostReference::Zero => Some(0.0),
    }
}

/// The reasoning cost c_rea(t) of every env step of a rollout against `l_ref`.
pub fn step_costs(o: &RolloutOutcome, l_ref: Option<f64>, cfg: &RewardConfig) -> Vec<f64> {
    let Some(l_ref) = l_ref else {
        return vec![0.0; o.steps.len()];
    };
    let mut cumulative = 0.0;
    o.steps
        .iter()
        .map(|s| {
            cumulative += s.reasoning_tokens as f64;
            if s.reasoning_tokens == 0 {
                return 0.0;
            }
            let l_t = match cfg.length_basis {
                LengthBasis::Cumulative => cumulative,
                LengthBasis::Step => s.reasoning_tokens as f64,
            };
            reasoning_cost(l_t, l_ref, cfg.l_window)
        })
        .collect()
}

/// Eq. 12: the discounted return of a rollout against `l_ref`.
pub fn task_return(o: &RolloutOutcome, l_ref: Option<f64>, cfg: &RewardConfig) -> f64 {
    let r = o.progress_rewards();
    let c = step_costs(o, l_ref, cfg);
    let n = r.len();
    let mut ret = 0.0;
    let mut discount = 1.0;
    for (t, (r_t, c_t)) in r.iter().zip(&c).enumerate() {
        let mut reward = r_t - cfg.cost_weight * c_t;
        if o.steps[t].reasoning_tokens > 0 {
            reward -= cfg.call_cost;
        }
        if t + 1 == n && o.success {
            reward += cfg.success_bonus;
        }
        ret += discount * reward;
        discount *= cfg.beta;
    }
    ret
}

/// The returns of one group of rollouts (of the same episode).
pub fn group_returns(group: &[RolloutOutcome], cfg: &RewardConfig) -> Vec<f64> {
    let l_ref = group_reference(group, cfg);
    group.iter().map(|o| task_return(o, l_ref, cfg)).collect()
}

/// Group-normalised advantages `(R - mean) / (std + eps)`; all-equal groups give zeros.
pub fn group_advantages(returns: &[f64], eps: f64) -> Vec<f64> {
    if returns.is_empty() {
        return Vec::new();
    }
    let lo = returns.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = returns.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if hi - lo <= 1e-12 * hi.abs().max(lo.abs()).max(1.0) {
        return vec![0.0; returns.len()];
    }
    let n = returns.len() as f64;
    let mean = returns.iter().sum::<f64>() / n;
    let var = returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n;
    let std = var.sqrt();
    returns.iter().map(|r| (r - mean) / (std + eps)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(d0: f64, steps: &[(f64, u32)], success: bool) -> RolloutOutcome {
        RolloutOutcome {
            initial_distance: d0,
            steps: steps
                .iter()
                .map(|&(d, t)| RewardStep {
                    distance_after: d,
                    reasoning_tokens: t,
                })
                .collect(),
            success,
        }
    }

    #[test]
    fn progress_cost_and_return_by_hand() {
        let cfg = RewardConfig {
            beta: 0.5,
            cost_weight: 1.0,
            l_window: 10.0,
            ..RewardConfig::default()
        };
        // D: 3 -> 2 -> 2.5 -> inf: r = [1, -0.5, 0].
        let o = outcome(3.0, &[(2.0, 5), (2.5, 0), (f64::INFINITY, 5)], false);
        assert_eq!(o.progress_rewards(), vec![1.0, -0.5, 0.0]);
        // Cumulative L: 5 at t1, 10 at t3; l_ref 2 -> c = [0.3, 0, 0.8].
        let c = step_costs(&o, Some(2.0), &cfg);
        assert!((c[0] - 0.3).abs() < 1e-12 && c[1] == 0.0 && (c[2] - 0.8).abs() < 1e-12);
        // R = (1 - 0.3) + 0.5 (-0.5) + 0.25 (0 - 0.8) = 0.7 - 0.25 - 0.2 = 0.25.
        assert!((task_return(&o, Some(2.0), &cfg) - 0.25).abs() < 1e-12);
        // Step basis: L_t = 5 at both reasoning steps -> c = [0.3, 0, 0.3].
        let step = RewardConfig {
            length_basis: LengthBasis::Step,
            ..cfg
        };
        assert!((step_costs(&o, Some(2.0), &step)[2] - 0.3).abs() < 1e-12);
        // No cost at all.
        assert_eq!(step_costs(&o, None, &cfg), vec![0.0; 3]);
        assert_eq!(reasoning_cost(100.0, 0.0, 10.0), 1.0);
        assert_eq!(reasoning_cost(1.0, 5.0, 10.0), 0.0);
        // Success bonus on the last step: + 0.25 * 2.
        let bonus = RewardConfig {
            success_bonus: 2.0,
            ..cfg
        };
        let s = RolloutOutcome {
            success: true,
            ..o.clone()
        };
        assert!((task_return(&s, Some(2.0), &bonus) - 0.75).abs() < 1e-12);
        // A call cost of 0.5 m at the two reasoning steps: - 0.5 - 0.25 * 0.5.
        let per_call = RewardConfig {
            call_cost: 0.5,
            ..cfg
        };
        assert!((task_return(&o, Some(2.0), &per_call) - (0.25 - 0.625)).abs() < 1e-12);
    }

    #[test]
    fn reference_length_rules() {
        let a = outcome(1.0, &[(0.0, 30)], true);
        let b = outcome(1.0, &[(0.0, 10), (0.0, 10)], true);
        let c = outcome(1.0, &[(0.0, 5)], false);
        assert_eq!(
            reference_length(&[a.clone(), b, c.clone()], NoSuccessRule::NoCost),
            Some(20.0)
        );
        let fails = [c.clone(), outcome(1.0, &[(0.0, 9)], false)];
        assert_eq!(
            reference_length(&fails, NoSuccessRule::ShortestAny),
            Some(5.0)
        );
        assert_eq!(reference_length(&fails, NoSuccessRule::Zero), Some(0.0));
        assert_eq!(reference_length(&fails, NoSuccessRule::NoCost), None);
        let _ = a;
    }

    #[test]
    fn a_zero_reference_charges_a_group_that_reasons_alike() {
        let cfg = RewardConfig {
            l_window: 10.0,
            beta: 1.0,
            ..RewardConfig::default()
        };
        let same = [
            outcome(1.0, &[(0.0, 20)], true),
            outcome(1.0, &[(0.0, 20)], true),
        ];
        // The paper's reference: both are the group's shortest success, nothing costs.
        assert_eq!(group_returns(&same, &cfg), vec![1.0, 1.0]);
        let zero = RewardConfig {
            reference: CostReference::Zero,
            ..cfg
        };
        // L_ref 0: 20 tokens over a 10-token window -> cost 1 each.
        assert_eq!(group_returns(&same, &zero), vec![0.0, 0.0]);
    }

    #[test]
    fn group_advantages_by_hand() {
        // [1, 2, 3]: mean 2, population std sqrt(2/3) = 0.816497 -> [-1.224745, 0, 1.224745].
        let a = group_advantages(&[1.0, 2.0, 3.0], 0.0);
        assert!((a[0] + 1.224745).abs() < 1e-6 && a[1].abs() < 1e-12);
        assert!((a[2] - 1.224745).abs() < 1e-6);
        assert!((a.iter().sum::<f64>()).abs() < 1e-12);
        assert_eq!(group_advantages(&[0.1 + 0.2; 5], 1e-8), vec![0.0; 5]);
        assert_eq!(group_advantages(&[4.0], 1e-8), vec![0.0]);
        assert!(group_advantages(&[], 1e-8).is_empty());
    }
}
