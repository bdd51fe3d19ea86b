//! Calibration of the prior's tau0 (AdaNav Eq. 8): run N validation episodes without
//! reasoning, take each episode's maximum of a per-step statistic, and set tau0 to a
//! percentile of those maxima (default: the 85th of 1,000 episodes).
//!
//! The statistic is by default the prior's own input, H_score (the running mean of the step
//! entropies, computed exactly as [`EntropyHistory::mean`] does), so that tau0 means "15 %
//! of episodes ever have H_score above it". The paper words the calibration on the step
//! entropy, which is also available ([`CalibrationStatistic::StepEntropy`]); but a running
//! mean stays far below single-step maxima (embedded model on 1,000 val_unseen episodes:
//! 85th percentile 1.111 nats for steps vs 0.576 for H_score), so that tau0 never fires.
//!
//! Percentiles use numpy's default "linear" rule: sort the n values, `h = (n - 1) q / 100`,
//! and interpolate between the values at `floor(h)` and `ceil(h)`. The result is saved as
//! JSON beside the model (`calibration.json`), written atomically.

use std::path::Path;

use adanav_eval::EpisodeRecord;
use serde::{Deserialize, Serialize};

use crate::config::{CalibrationStatistic, PriorConfig};
use crate::error::{CoreError, Result};
use crate::history::{EntropyHistory, HistoryConfig};
use crate::io::{read_json, write_json};

/// Conventional file name of a calibration beside the model.
pub const CALIBRATION_FILE: &str = "calibration.json";

/// A calibrated tau0 and how it was obtained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// tau0, nats.
    pub tau0: f64,
    /// The percentile used, in [0, 100].
    pub percentile: f64,
    /// Episodes whose maxima entered the percentile.
    pub episodes: usize,
    /// Episodes skipped because they had no finite step entropy.
    pub skipped: usize,
    /// The interpolation rule ("linear", numpy's default).
    pub interpolation: String,
    /// The statistic whose per-episode maxima were used (files written before it existed
    /// used the step entropy).
    #[serde(default = "step_entropy")]
    pub statistic: CalibrationStatistic,
    /// Population standard deviation of the per-episode maxima, nats: the unit of the
    /// prior's delta and sigma when `PriorConfig::units` is `spread` (0 in files written
    /// before it existed: recalibrate to use spread units).
    #[serde(default)]
    pub spread: f64,
    /// Identity of the model whose records were calibrated (the `model` of their run's
    /// run.json), when known: a threshold of one model means nothing for another's
    /// entropies, so [`Calibration::check_model`] refuses the mix.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<serde_json::Value>,
}

fn step_entropy() -> CalibrationStatistic {
    CalibrationStatistic::StepEntropy
}

/// numpy-style linear-interpolation percentile `q` in [0, 100] of `values` (non-finite
/// values are an error; so is an empty slice).
pub fn percentile_linear(values: &[f64], q: f64) -> Result<f64> {
    if values.is_empty() {
        return Err(CoreError::Calibration {
            problem: "no values to take a percentile of".into(),
        });
    }
    if !(0.0..=100.0).contains(&q) {
        return Err(CoreError::config(
            "calibration.percentile",
            format!("{q} is outside [0, 100]"),
        ));
    }
    if values.iter().any(|v| !v.is_finite()) {
        return Err(CoreError::Calibration {
            problem: "a value is not finite".into(),
        });
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let h = (v.len() - 1) as f64 * q / 100.0;
    let lo = h.floor() as usize;
    let hi = h.ceil() as usize;
    Ok(v[lo] + (h - lo as f64) * (v[hi] - v[lo]))
}

/// The maximum finite step entropy of a record, `None` when it has none.
pub fn episode_max_entropy(record: &EpisodeRecord) -> Option<f64> {
    record
        .entropies()
        .into_iter()
        .filter(|h| h.is_finite())
        .reduce(f64::max)
}

/// The maximum H_score (running mean of the step entropies so far, as the agent's
/// [`EntropyHistory`] computes it) over a record, `None` when it has no finite step entropy.
pub fn episode_max_h_score(record: &EpisodeRecord) -> Option<f64> {
    let entropies = record.entropies();
    if !entropies.iter().any(|h| h.is_finite()) {
        return None;
    }
    let mut history = EntropyHistory::new(HistoryConfig::default(), 1);
    let mut max = f64::NEG_INFINITY;
    for h in entropies {
        history.push(h);
        max = max.max(history.mean());
    }
    Some(max)
}

/// tau0 from records of episodes run without reasoning: the `percentile` of the
/// per-episode maxima of `statistic`.
pub fn calibrate_tau0(
    records: &[EpisodeRecord],
    percentile: f64,
    statistic: CalibrationStatistic,
) -> Result<Calibration> {
    // An episode counted twice (records of two runs mixed) would shift the percentile.
    let mut seen = std::collections::BTreeSet::new();
    if let Some(r) = records.iter().find(|r| !seen.insert(r.episode_id.as_str())) {
        return Err(CoreError::Calibration {
            problem: format!(
                "episode {} appears more than once among the {} records: the records of two \
                 runs were mixed; rerun the calibration episodes into an empty directory",
                r.episode_id,
                records.len()
            ),
        });
    }
    let per_episode = match statistic {
        CalibrationStatistic::HScore => episode_max_h_score,
        CalibrationStatistic::StepEntropy => episode_max_entropy,
    };
    let maxima: Vec<f64> = records.iter().filter_map(per_episode).collect();
    if maxima.is_empty() {
        return Err(CoreError::Calibration {
            problem: format!(
                "none of the {} episodes has a step entropy; run them with the `none` \
                 trigger through the agent loop so that entropies are recorded",
                records.len()
            ),
        });
    }
    let n = maxima.len() as f64;
    let mean = maxima.iter().sum::<f64>() / n;
    let spread = (maxima.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / n).sqrt();
    Ok(Calibration {
        model: None,
        spread,
        tau0: percentile_linear(&maxima, percentile)?,
        percentile,
        episodes: maxima.len(),
        skipped: records.len() - maxima.len(),
        interpolation: "linear".into(),
        statistic,
    })
}

impl Calibration {
    /// `prior` with this calibration's tau0 and spread.
    pub fn apply(&self, prior: PriorConfig) -> PriorConfig {
        PriorConfig {
            tau0: self.tau0,
            spread: self.spread,
            ..prior
        }
    }

    /// Checks that this calibration was made with `model` (an identity as in run.json);
    /// a calibration that does not record its model passes. `path` names the file in the
    /// error.
    pub fn check_model(&self, model: &serde_json::Value, path: &Path) -> Result<()> {
        match &self.model {
            Some(m) if m != model => Err(CoreError::Calibration {
                problem: format!(
                    "{}: field `model` is {m}, but the model evaluated is {model}: tau0 of one \
                     model's entropies means nothing for another's; calibrate on this model's \
                     records (adanav eval --reasoning none, then adanav calibrate)",
                    path.display()
                ),
            }),
            _ => Ok(()),
        }
    }

    /// Writes the calibration as JSON, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        write_json(path, self)
    }

    /// Reads a calibration written by [`Calibration::save`].
    pub fn load(path: &Path) -> Result<Self> {
        read_json(path, "calibration")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use adanav_eval::StepRecord;

    #[test]
    fn percentile_matches_numpy_linear() {
        // np.percentile([1, 2, 3, 4], 85) = 1 + 2.55 * ... : h = 3 * 0.85 = 2.55 ->
        // 3 + 0.55 * (4 - 3) = 3.55.
        assert!((percentile_linear(&[4.0, 1.0, 3.0, 2.0], 85.0).unwrap() - 3.55).abs() < 1e-12);
        assert_eq!(percentile_linear(&[7.0], 85.0).unwrap(), 7.0);
        assert_eq!(percentile_linear(&[1.0, 5.0], 0.0).unwrap(), 1.0);
        assert_eq!(percentile_linear(&[1.0, 5.0], 100.0).unwrap(), 5.0);
        assert!(percentile_linear(&[], 50.0).is_err());
        assert!(percentile_linear(&[1.0], 101.0).is_err());
    }

    fn record(entropies: &[f64]) -> EpisodeRecord {
        static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let id = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        EpisodeRecord {
            episode_id: format!("ep{id}"),
            steps: entropies
                .iter()
                .map(|&h| StepRecord {
                    entropy: Some(h),
                    ..StepRecord::default()
                })
                .collect(),
            ..EpisodeRecord::default()
        }
    }

    #[test]
    fn calibration_from_records_and_round_trip() {
        // Maxima 0.5, 1.0, 2.0 (+ one empty episode skipped); 50th percentile = 1.0.
        let recs = vec![
            record(&[0.1, 0.5]),
            record(&[1.0, 0.2]),
            record(&[2.0]),
            record(&[]),
        ];
        let c = calibrate_tau0(&recs, 50.0, CalibrationStatistic::StepEntropy).unwrap();
        assert_eq!((c.tau0, c.episodes, c.skipped), (1.0, 3, 1));
        // Maxima 0.5, 1.0, 2.0: mean 7/6, population variance ((2/3)^2 + (1/6)^2 +
        // (5/6)^2) / 3 = 7/18.
        assert!(
            (c.spread - (7.0f64 / 18.0).sqrt()).abs() < 1e-12,
            "{}",
            c.spread
        );
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(CALIBRATION_FILE);
        c.save(&p).unwrap();
        assert_eq!(Calibration::load(&p).unwrap(), c);
        assert!(calibrate_tau0(&[record(&[])], 85.0, CalibrationStatistic::HScore).is_err());
        // The same episode twice (two runs' records mixed) is refused, naming it.
        let twice = vec![recs[0].clone(), recs[1].clone(), recs[0].clone()];
        let e = calibrate_tau0(&twice, 50.0, CalibrationStatistic::HScore).unwrap_err();
        assert!(
            e.to_string().contains(&recs[0].episode_id) && e.to_string().contains("more than once"),
            "{e}"
        );
    }

    #[test]
    fn h_score_maxima_are_running_mean_maxima() {
        // Running means: [0.1, 0.3] -> 0.3; [1.0, 0.6] -> 1.0; [0.2, 0.2, 1.1] -> 0.5.
        let recs = vec![
            record(&[0.1, 0.5]),
            record(&[1.0, 0.2]),
            record(&[0.2, 0.2, 1.1]),
        ];
        assert!((episode_max_h_score(&recs[0]).unwrap() - 0.3).abs() < 1e-12);
        assert!((episode_max_h_score(&recs[2]).unwrap() - 0.5).abs() < 1e-12);
        let c = calibrate_tau0(&recs, 50.0, CalibrationStatistic::HScore).unwrap();
        assert!((c.tau0 - 0.5).abs() < 1e-12);
        assert_eq!(c.statistic, CalibrationStatistic::HScore);
        let s = calibrate_tau0(&recs, 50.0, CalibrationStatistic::StepEntropy).unwrap();
        assert!((s.tau0 - 1.0).abs() < 1e-12);
        // A file from before the statistic was recorded reads as step entropy.
        let old: Calibration = serde_json::from_str(
            r#"{"tau0":1.0,"percentile":85.0,"episodes":3,"skipped":0,"interpolation":"linear"}"#,
        )
        .unwrap();
        assert_eq!(old.statistic, CalibrationStatistic::StepEntropy);
        assert_eq!(old.model, None);
    }

    #[test]
    fn a_calibration_of_another_model_is_refused() {
        let mut c = calibrate_tau0(&[record(&[0.5])], 50.0, CalibrationStatistic::HScore).unwrap();
        let p = Path::new("runs/base/calibration.json");
        let a = serde_json::json!({"weights": "aaaa"});
        let b = serde_json::json!({"weights": "bbbb"});
        assert!(c.check_model(&a, p).is_ok(), "unrecorded model passes");
        c.model = Some(a.clone());
        assert!(c.check_model(&a, p).is_ok());
        let e = c.check_model(&b, p).unwrap_err().to_string();
        assert!(
            e.contains("runs/base/calibration.json") && e.contains("`model`"),
            "{e}"
        );
    }
}
