//! The uncertainty prior (AdaNav Eq. 8): with `H_score` the mean of the step entropies so
//! far, `p_prior(m) ∝ exp(-|H_score - tau_m| / sigma)` over k = 0 (no reasoning),
//! 1..=|M| (the enabled modes in order). Low uncertainty favours no reasoning; rising
//! uncertainty moves the mass to later modes. Paper defaults: tau0 at the 85th percentile of
//! per-episode maxima (see [`crate::calibrate`]), delta 0.2, sigma 0.15.
//!
//! The centres are `tau_k = tau0 + (k + centre_offset) delta`. Eq. 8 read literally
//! (`centre_offset` 0) makes tau0 the no-reasoning centre, so the prior's argmax reasons
//! only above tau0 + delta / 2; our default -0.5 puts that switch at tau0 itself, the
//! threshold the calibration sets ("reason once uncertainty exceeds tau0"). Why it matters:
//! with the literal reading and tau0 calibrated on step-entropy maxima, the embedded model's
//! prior reasoned at none of 62,339 val_unseen decisions (BENCHMARKS.md).
//!
//! delta and sigma are nats by default, as in the paper. With `units = spread` they are
//! multiples of the calibrated spread of per-episode maxima (`PriorConfig::units`), so that
//! a model whose entropies are smaller than a 7B VLM's still meets every centre.

use crate::config::PriorConfig;

/// The prior over `num_outputs` outputs for a given H_score (a probability vector).
/// Computed with the max logit subtracted, so it never underflows to all zeros.
pub fn prior_probs(cfg: &PriorConfig, h_score: f64, num_outputs: usize) -> Vec<f64> {
    let h = if h_score.is_finite() { h_score } else { 0.0 };
    let logits: Vec<f64> = (0..num_outputs)
        .map(|k| {
            let tau = cfg.tau0 + (k as f64 + cfg.centre_offset) * cfg.delta_nats();
            -(h - tau).abs() / cfg.sigma_nats()
        })
        .collect();
    let m = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let exps: Vec<f64> = logits.iter().map(|l| (l - m).exp()).collect();
    let z: f64 = exps.iter().sum();
    exps.into_iter().map(|e| e / z).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_formula_by_hand() {
        let cfg = PriorConfig {
            tau0: 1.0,
            delta: 0.2,
            sigma: 0.15,
            centre_offset: 0.0,
            ..PriorConfig::default()
        };
        // H_score = 1.1, taus 1.0, 1.2, 1.4, 1.6: distances 0.1, 0.1, 0.3, 0.5.
        // Weights exp(-d/0.15): e^-0.6667 = 0.513417, 0.513417, e^-2 = 0.135335,
        // e^-3.3333 = 0.035674; sum 1.197843 -> 0.428618, 0.428618, 0.112982, 0.029782.
        let p = prior_probs(&cfg, 1.1, 4);
        let want = [0.428618, 0.428618, 0.112982, 0.029782];
        for (a, b) in p.iter().zip(want) {
            assert!((a - b).abs() < 1e-5, "{p:?}");
        }
        // Far below tau0: all distances differ by 0.2 -> ratio e^(-0.2/0.15) = 0.263597.
        let p = prior_probs(&cfg, -50.0, 3);
        assert!((p[1] / p[0] - 0.263597).abs() < 1e-5);
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        // Far above: the last mode wins.
        let p = prior_probs(&cfg, 9.0, 4);
        assert!(p[3] > p[2] && p[2] > p[1] && p[1] > p[0]);
    }

    #[test]
    fn default_offset_switches_to_reasoning_at_tau0() {
        let cfg = PriorConfig {
            tau0: 0.6,
            ..PriorConfig::default()
        };
        // Centres 0.5 (none), 0.7, 0.9, 1.1: equal mass on none and mode 1 exactly at tau0.
        let p = prior_probs(&cfg, 0.6, 4);
        assert!((p[0] - p[1]).abs() < 1e-12, "{p:?}");
        let below = prior_probs(&cfg, 0.59, 4);
        let above = prior_probs(&cfg, 0.61, 4);
        assert!(below[0] > below[1] && above[1] > above[0]);
        // The literal offset moves the switch up by delta / 2.
        let literal = PriorConfig {
            centre_offset: 0.0,
            ..cfg
        };
        let p = prior_probs(&literal, 0.69, 4);
        assert!(p[0] > p[1]);
        let p = prior_probs(&literal, 0.71, 4);
        assert!(p[1] > p[0]);
    }

    #[test]
    fn spread_units_scale_delta_and_sigma() {
        let nats = PriorConfig {
            tau0: 0.5,
            delta: 0.04,
            sigma: 0.03,
            ..PriorConfig::default()
        };
        let spread = PriorConfig {
            delta: 1.0,
            sigma: 0.75,
            units: crate::config::PriorUnits::Spread,
            spread: 0.04,
            ..nats
        };
        for h in [0.3, 0.49, 0.52, 0.6, 0.9] {
            let (a, b) = (prior_probs(&nats, h, 4), prior_probs(&spread, h, 4));
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() < 1e-12, "{h}: {a:?} vs {b:?}");
            }
        }
        assert!((spread.reasoning_threshold() - 0.5).abs() < 1e-12);
        // At the paper's nats, an H_score range of 0.45-0.6 never reaches the second mode's
        // centre (tau0 + 1.5 delta = 0.8); in spread units it does.
        let paper = PriorConfig {
            tau0: 0.5,
            ..PriorConfig::default()
        };
        let argmax = |p: Vec<f64>| {
            p.iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map(|(i, _)| i)
                .unwrap()
        };
        assert_eq!(argmax(prior_probs(&paper, 0.6, 4)), 1);
        assert_eq!(argmax(prior_probs(&spread, 0.56, 4)), 2);
        assert_eq!(argmax(prior_probs(&spread, 0.6, 4)), 3);
        assert!(spread.validate().is_ok());
        let e = PriorConfig {
            spread: 0.0,
            ..spread
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("prior.spread"), "{e}");
    }
}
