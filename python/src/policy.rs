//! The trigger options of `adanav eval` (`--reasoning`, `--uar`, `--calibration`,
//! `--modes`) for the Python entry points, resolved the way the CLI resolves them.

use std::path::Path;

use adanav::{Calibration, ModeSetKind, PriorConfig, TriggerKind};
use adanav_eval::ReasoningMode;
use adanav_run::{LearnedPolicy, Reasoning};
use pyo3::prelude::*;

use crate::err;

/// A reasoning mode from its name.
pub(crate) fn mode_named(name: &str) -> PyResult<ReasoningMode> {
    serde_json::from_value(serde_json::Value::String(name.replace('-', "_"))).map_err(|_| {
        err(format!(
            "mode {name:?}: use description, summary, error_correction or generic"
        ))
    })
}

/// The enabled modes from `all`, `generic` or one mode's name.
pub(crate) fn modes_named(name: &str) -> PyResult<ModeSetKind> {
    match name {
        "all" => Ok(ModeSetKind::All),
        "generic" => Ok(ModeSetKind::Generic),
        other => Ok(ModeSetKind::Single(mode_named(other).map_err(|_| {
            err(format!(
                "modes {other:?}: use all, description, summary, error_correction or generic"
            ))
        })?)),
    }
}

/// The trigger kind of a lambda-based `reasoning` value, `None` for the heuristics.
pub(crate) fn learned_kind(reasoning: &str) -> Option<TriggerKind> {
    match reasoning {
        "prior" => Some(TriggerKind::PriorOnly),
        "learned" => Some(TriggerKind::LearnedOnly),
        "adanav" => Some(TriggerKind::AdaNav),
        _ => None,
    }
}

/// `--reasoning` with `--uar` / `--calibration`: the heuristic trigger, or the
/// lambda-based policy (whose trained modes replace `modes`).
pub(crate) fn resolve(
    reasoning: &str,
    uar: Option<&Path>,
    calibration: Option<&Path>,
    modes: ModeSetKind,
) -> PyResult<(Reasoning, Option<LearnedPolicy>, ModeSetKind)> {
    let Some(kind) = learned_kind(reasoning) else {
        let r: Reasoning = reasoning
            .parse()
            .map_err(|e: String| err(format!("reasoning {e}, prior, learned or adanav")))?;
        return Ok((r, None, modes));
    };
    if let Some(dir) = uar {
        let (policy, trained) = LearnedPolicy::from_run(dir, kind)
            .map_err(|e| err(format!("reading the training run {}: {e}", dir.display())))?;
        return Ok((Reasoning::None, Some(policy), trained));
    }
    match (kind, calibration) {
        (TriggerKind::PriorOnly, Some(p)) => {
            let cal =
                Calibration::load(p).map_err(|e| err(format!("reading {}: {e}", p.display())))?;
            // As `adanav eval --calibration`: delta and sigma in calibrated spreads; a
            // calibration written before spreads were recorded keeps the paper's nats.
            let policy = LearnedPolicy::prior_only(cal.apply(if cal.spread > 0.0 {
                PriorConfig::in_spreads()
            } else {
                PriorConfig::default()
            }));
            Ok((Reasoning::None, Some(policy), modes))
        }
        _ => Err(err(format!(
            "reasoning {reasoning:?} needs uar=<adanav train run directory>{}",
            if kind == TriggerKind::PriorOnly {
                " or calibration=<calibration.json>"
            } else {
                ""
            }
        ))),
    }
}
