//! Operating points at a calls budget: a trigger that scores its decisions (the prior, a
//! learned block, AdaNav) reasons when p_final's reasoning mass reaches a threshold
//! ([`adanav::Trigger::threshold`]), and the threshold is chosen on a calibration split so
//! that the trigger reasons `budget` times per episode there. Beside the paper's argmax,
//! these points place a trained block on the SR-versus-calls frontier at the number of
//! calls a fixed interval spends, which is the comparison that says whether it reasons
//! at the right moments.
//!
//! The search bisects the threshold's logit in [-`LOGIT_RANGE`, `LOGIT_RANGE`]: calls per
//! episode fall as the threshold rises (each probe is a run over the calibration
//! episodes), and the probe closest to the budget is kept (ties to fewer calls).

use serde::{Deserialize, Serialize};

use adanav::{EnvSource, NavEnv, NavModel};

use crate::agent_spec::AgentSpec;
use crate::error::EvalRunError;

/// Half-width of the searched threshold logits.
const LOGIT_RANGE: f64 = 16.0;

/// Probes of the bisection.
pub const PROBES: usize = 10;

/// What the search found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BudgetPoint {
    /// The calls per episode asked for.
    pub budget: f64,
    /// The chosen threshold on the reasoning mass.
    pub threshold: f64,
    /// Calls per episode at it on the calibration episodes.
    pub calls_per_episode: f64,
    /// Calibration episodes.
    pub episodes: usize,
    /// Every probe: (threshold, calls per episode).
    pub probes: Vec<(f64, f64)>,
}

/// Reasoning calls per episode of `spec` over every episode of `source`.
pub fn calls_per_episode<M, S>(
    model: &mut M,
    spec: &AgentSpec,
    source: &S,
    batch: usize,
) -> Result<f64, EvalRunError>
where
    M: NavModel,
    S: EnvSource,
    S::Env: NavEnv<Obs = M::Obs>,
{
    let agent = spec.build(model.feature_dims())?;
    let mut calls = 0u64;
    let envs = (0..source.len()).map(|i| source.make(i).map(|e| (e, 0u64)));
    agent.run_stream(model, envs, batch.max(1), |_, r| {
        calls += r
            .record
            .reasoning_calls
            .values()
            .map(|&c| c as u64)
            .sum::<u64>();
        Ok(())
    })?;
    Ok(calls as f64 / source.len().max(1) as f64)
}

/// The threshold at which `spec`'s lambda-based policy reasons `budget` times per episode
/// on `source`; `progress` gets a line per probe.
pub fn calibrate_threshold<M, S>(
    model: &mut M,
    spec: &AgentSpec,
    source: &S,
    budget: f64,
    batch: usize,
    mut progress: impl FnMut(&str),
) -> Result<BudgetPoint, EvalRunError>
where
    M: NavModel,
    S: EnvSource,
    S::Env: NavEnv<Obs = M::Obs>,
{
    if !(budget.is_finite() && budget > 0.0) {
        return Err(adanav::CoreError::config("budget", "must be a number of calls > 0").into());
    }
    if spec.policy.is_none() {
        return Err(adanav::CoreError::config(
            "budget",
            "needs a trigger that scores its decisions (--reasoning prior, learned or adanav)",
        )
        .into());
    }
    if source.len() == 0 {
        return Err(adanav::CoreError::config("budget", "no calibration episodes").into());
    }
    let sigmoid = |x: f64| 1.0 / (1.0 + (-x).exp());
    let (mut lo, mut hi) = (-LOGIT_RANGE, LOGIT_RANGE);
    let mut probes: Vec<(f64, f64)> = Vec::with_capacity(PROBES);
    for _ in 0..PROBES {
        let x = 0.5 * (lo + hi);
        let t = sigmoid(x);
        let mut probe = spec.clone();
        if let Some(p) = probe.policy.as_mut() {
            p.threshold = Some(t);
        }
        let calls = calls_per_episode(model, &probe, source, batch)?;
        progress(&format!(
            "budget {budget}: threshold {t:.6} -> {calls:.2} calls/episode"
        ));
        probes.push((t, calls));
        if calls > budget {
            lo = x; // too many calls: raise the threshold
        } else {
            hi = x;
        }
    }
    let best = probes
        .iter()
        .copied()
        .min_by(|a, b| {
            let da = (a.1 - budget).abs();
            let db = (b.1 - budget).abs();
            da.total_cmp(&db).then(a.1.total_cmp(&b.1))
        })
        .unwrap_or((1.0, 0.0));
    Ok(BudgetPoint {
        budget,
        threshold: best.0,
        calls_per_episode: best.1,
        episodes: source.len(),
        probes,
    })
}
