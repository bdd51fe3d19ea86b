//! Analyses of evaluation records behind the paper's figures and tables:
//!
//! - [`entropy_by_step`]: Fig. 3, mean action entropy per decision step over successful vs
//!   failed episodes (failures stay uncertain; successes settle), with the standard error of
//!   each step's mean for a 95 % band.
//! - [`reasoning_steps_histogram`]: Fig. 4a, how many reasoning calls a trajectory makes.
//! - [`mode_by_step`]: Fig. 4b, when each reasoning mode is invoked along the episode.
//! - [`hard_trigger_share`]: Table 4, the share of reasoning triggers that fall in "hard"
//!   episodes, those the base model (no reasoning) fails, from decision step 1 on (the
//!   paper leaves out step 0), with Wilson intervals.
//! - [`random_matched_rate`]: the reasoning rate that configures the "random (matched
//!   rate)" trigger baseline of the ablations.
//!
//! Step indices are 0-based decision steps (one model decision each, as in
//! [`StepRecord`](adanav_eval::StepRecord)). Success means `metrics.success > 0.5`.

use std::collections::{BTreeMap, HashMap};

use adanav_eval::record::non_finite;
use adanav_eval::stats::{wilson, Interval, Z95};
use adanav_eval::{EpisodeRecord, ReasoningMode};
use serde::{Deserialize, Serialize};

use crate::error::{ReportError, Result};

/// Mean of a per-step quantity at one decision step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepStat {
    /// Decision step index (0-based).
    pub step: usize,
    /// Mean over the episodes that have a value at this step.
    pub mean: f64,
    /// Number of episodes that entered the mean.
    pub count: usize,
    /// Standard error of the mean: the sample standard deviation (n - 1) of the episodes'
    /// values at this step over `sqrt(count)`; NaN for fewer than 2 episodes.
    #[serde(default = "nan", with = "non_finite")]
    pub std_err: f64,
}

fn nan() -> f64 {
    f64::NAN
}

impl StepStat {
    /// The normal 95 % interval of the mean, `mean +- 1.96 std_err` (NaN ends for fewer
    /// than 2 episodes).
    pub fn ci95(&self) -> Interval {
        Interval {
            estimate: self.mean,
            lo: self.mean - Z95 * self.std_err,
            hi: self.mean + Z95 * self.std_err,
        }
    }
}

/// Fig. 3: action entropy by decision step for successful and failed episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EntropyCurves {
    /// Per-step means over successful episodes (steps with no value are absent).
    pub success: Vec<StepStat>,
    /// Per-step means over failed episodes.
    pub failure: Vec<StepStat>,
    /// Mean over every step of every successful episode, nats (`None` without any).
    pub mean_success: Option<f64>,
    /// Mean over every step of every failed episode, nats (`None` without any).
    pub mean_failure: Option<f64>,
    /// Successful episodes.
    pub n_success: usize,
    /// Failed episodes.
    pub n_failure: usize,
    /// Steps without a recorded entropy (skipped).
    pub skipped_steps: usize,
}

/// Success of a scored record, or the error naming it.
fn success(r: &EpisodeRecord, what: &'static str) -> Result<bool> {
    r.metrics
        .map(|m| m.success > 0.5)
        .ok_or_else(|| ReportError::Unscored {
            episode_id: r.episode_id.clone(),
            what,
        })
}

/// Accumulates per-step values for one group of episodes.
#[derive(Default)]
struct StepAcc {
    values: Vec<Vec<f64>>,
    total: f64,
    n: usize,
}

impl StepAcc {
    fn add(&mut self, step: usize, v: f64) {
        if self.values.len() <= step {
            self.values.resize_with(step + 1, Vec::new);
        }
        self.values[step].push(v);
        self.total += v;
        self.n += 1;
    }

    fn finish(self) -> (Vec<StepStat>, Option<f64>) {
        let stats = self
            .values
            .iter()
            .enumerate()
            .filter(|(_, v)| !v.is_empty())
            .map(|(step, v)| {
                let count = v.len();
                let mean = v.iter().sum::<f64>() / count as f64;
                let std_err = if count < 2 {
                    f64::NAN
                } else {
                    let ss: f64 = v.iter().map(|x| (x - mean).powi(2)).sum();
                    (ss / (count - 1) as f64).sqrt() / (count as f64).sqrt()
                };
                StepStat {
                    step,
                    mean,
                    count,
                    std_err,
                }
            })
            .collect();
        let mean = (self.n > 0).then(|| self.total / self.n as f64);
        (stats, mean)
    }
}

/// The steps of `r` at which the model was called (action text, entropy or reasoning
/// recorded): the decision steps. Steps that only executed primitives queued by an earlier
/// action text are left out. Records without any model detail (external agents scored by
/// `adanav score`) count every step.
pub fn decision_steps(r: &EpisodeRecord) -> Vec<&adanav_eval::StepRecord> {
    let decided = |s: &&adanav_eval::StepRecord| {
        s.action_text.is_some() || s.entropy.is_some() || s.mode.is_some()
    };
    if r.steps.iter().any(|s| decided(&s)) {
        r.steps.iter().filter(decided).collect()
    } else {
        r.steps.iter().collect()
    }
}

/// Fig. 3: mean action entropy ([`StepRecord::entropy`](adanav_eval::StepRecord)) at each
/// decision step, separately over successful and failed episodes, with the standard error
/// of each mean over the episodes' values at that step ([`StepStat::ci95`]: mean +- 1.96
/// standard errors). Non-finite entropies are skipped like missing ones. Every record must
/// be scored.
pub fn entropy_by_step(records: &[EpisodeRecord]) -> Result<EntropyCurves> {
    let (mut ok, mut bad) = (StepAcc::default(), StepAcc::default());
    let (mut n_success, mut n_failure, mut skipped) = (0, 0, 0);
    for r in records {
        let acc = if success(r, "the entropy-by-step analysis")? {
            n_success += 1;
            &mut ok
        } else {
            n_failure += 1;
            &mut bad
        };
        for (i, s) in decision_steps(r).into_iter().enumerate() {
            match s.entropy.filter(|h| h.is_finite()) {
                Some(h) => acc.add(i, h),
                None => skipped += 1,
            }
        }
    }
    let (success, mean_success) = ok.finish();
    let (failure, mean_failure) = bad.finish();
    Ok(EntropyCurves {
        success,
        failure,
        mean_success,
        mean_failure,
        n_success,
        n_failure,
        skipped_steps: skipped,
    })
}

/// Fig. 4a: `(reasoning calls in a trajectory, episodes with that many)` for every call
/// count from 0 to the largest seen (empty input gives an empty list). Calls are the
/// record's per-mode totals ([`EpisodeRecord::total_reasoning_calls`]).
pub fn reasoning_steps_histogram(records: &[EpisodeRecord]) -> Vec<(u32, usize)> {
    let Some(max) = records.iter().map(|r| r.total_reasoning_calls()).max() else {
        return Vec::new();
    };
    let mut counts = vec![0usize; max as usize + 1];
    for r in records {
        counts[r.total_reasoning_calls() as usize] += 1;
    }
    counts
        .into_iter()
        .enumerate()
        .map(|(calls, n)| (calls as u32, n))
        .collect()
}

/// Reasoning invocations in one bin of decision steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModeBin {
    /// First decision step of the bin (0-based).
    pub step_start: usize,
    /// One past the last decision step of the bin (`step_start + bin`).
    pub step_end: usize,
    /// Invocations by mode (modes never invoked in the bin are absent).
    pub counts: BTreeMap<ReasoningMode, usize>,
    /// Decision steps in this bin over all episodes (the denominator of a per-step rate).
    pub decision_steps: usize,
}

impl ModeBin {
    /// Invocations of `mode` in this bin.
    pub fn count(&self, mode: ReasoningMode) -> usize {
        self.counts.get(&mode).copied().unwrap_or(0)
    }

    /// Invocations of all modes in this bin.
    pub fn total(&self) -> usize {
        self.counts.values().sum()
    }
}

fn check_bin(bin: usize) -> Result<()> {
    if bin == 0 {
        return Err(ReportError::Invalid {
            what: "step bin size",
            problem: "0 steps; use 1 or more".into(),
        });
    }
    Ok(())
}

/// Fig. 4b: reasoning invocations (steps whose `mode` is set) per bin of `bin` decision
/// steps, by mode. Bins run from step 0 to the longest episode, empty bins included.
pub fn mode_by_step(records: &[EpisodeRecord], bin: usize) -> Result<Vec<ModeBin>> {
    check_bin(bin)?;
    let longest = records
        .iter()
        .map(|r| decision_steps(r).len())
        .max()
        .unwrap_or(0);
    let mut bins: Vec<ModeBin> = (0..longest.div_ceil(bin))
        .map(|b| ModeBin {
            step_start: b * bin,
            step_end: (b + 1) * bin,
            counts: BTreeMap::new(),
            decision_steps: 0,
        })
        .collect();
    for r in records {
        for (i, s) in decision_steps(r).into_iter().enumerate() {
            let b = &mut bins[i / bin];
            b.decision_steps += 1;
            if let Some(m) = s.mode {
                *b.counts.entry(m).or_insert(0) += 1;
            }
        }
    }
    Ok(bins)
}

/// The first decision step [`hard_trigger_share`] counts: the paper's Table 4 analysis
/// leaves out step 0, where a trigger fires from the start-of-episode context alone (no
/// step of the episode has been seen yet), whatever the episode's difficulty.
pub const HARD_SHARE_FIRST_STEP: usize = 1;

/// The hard-episode share of reasoning triggers in one bin of decision steps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HardBin {
    /// First decision step of the bin (0-based).
    pub step_start: usize,
    /// One past the last decision step of the bin.
    pub step_end: usize,
    /// Share of this bin's triggers that are in hard episodes (`None` without triggers).
    pub share: Option<f64>,
    /// Triggers in this bin (steps before the first counted step are left out).
    pub triggers: usize,
    /// Of those, triggers in hard episodes.
    #[serde(default)]
    pub in_hard: usize,
}

impl HardBin {
    /// The 95 % Wilson interval of [`share`](HardBin::share) (`None` without triggers).
    pub fn ci95(&self) -> Option<Interval> {
        (self.triggers > 0).then(|| wilson(self.in_hard as u64, self.triggers as u64, Z95))
    }
}

/// Table 4: how many of a variant's reasoning triggers fall in hard episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HardShare {
    /// Share of the counted triggers that are in hard episodes (`None` without triggers).
    pub overall: Option<f64>,
    /// Reasoning triggers (steps with a mode) of the variant from decision step
    /// [`first_step`](HardShare::first_step) on.
    pub triggers: usize,
    /// Triggers in hard episodes.
    pub in_hard: usize,
    /// Episodes of the variant.
    pub episodes: usize,
    /// Of those, hard ones (failed by the base variant).
    pub hard_episodes: usize,
    /// Share of the variant's decision steps (from `first_step` on) that are in hard
    /// episodes: the share a trigger placed uniformly at random over those steps would
    /// reach (`None` without steps).
    pub chance: Option<f64>,
    /// The share by bin of decision steps, from step 0 to the longest episode (bins are
    /// aligned with [`mode_by_step`]'s; the first bin holds no step before `first_step`).
    pub by_step: Vec<HardBin>,
    /// The first decision step counted ([`HARD_SHARE_FIRST_STEP`] for
    /// [`hard_trigger_share`]).
    #[serde(default)]
    pub first_step: usize,
    /// Triggers before `first_step`, left out of every share.
    #[serde(default)]
    pub excluded_triggers: usize,
}

impl HardShare {
    /// The 95 % Wilson interval of [`overall`](HardShare::overall) (`None` without
    /// triggers).
    pub fn overall_ci95(&self) -> Option<Interval> {
        (self.triggers > 0).then(|| wilson(self.in_hard as u64, self.triggers as u64, Z95))
    }
}

/// Table 4: "hard" episodes are those the `base` variant (no reasoning) failed; this gives
/// the share of `variant`'s reasoning triggers that fall in them, overall and per bin of
/// `bin` decision steps, counting triggers and steps from decision step
/// [`HARD_SHARE_FIRST_STEP`] = 1 on, as the paper does (it excludes step 0, where every
/// trigger fires from the start-of-episode context). Episodes join by id: each variant
/// episode must be in `base`, and the base records must be scored.
pub fn hard_trigger_share(
    variant: &[EpisodeRecord],
    base: &[EpisodeRecord],
    bin: usize,
) -> Result<HardShare> {
    hard_trigger_share_from(variant, base, bin, HARD_SHARE_FIRST_STEP)
}

/// [`hard_trigger_share`] counting triggers and decision steps from `first_step` on (0
/// counts every step).
pub fn hard_trigger_share_from(
    variant: &[EpisodeRecord],
    base: &[EpisodeRecord],
    bin: usize,
    first_step: usize,
) -> Result<HardShare> {
    check_bin(bin)?;
    let mut base_success: HashMap<&str, bool> = HashMap::with_capacity(base.len());
    for r in base {
        base_success.insert(&r.episode_id, success(r, "the hard-episode trigger share")?);
    }
    let longest = variant
        .iter()
        .map(|r| decision_steps(r).len())
        .max()
        .unwrap_or(0);
    // Per bin: (triggers, in hard).
    let mut bins = vec![(0usize, 0usize); longest.div_ceil(bin)];
    let (mut triggers, mut in_hard, mut hard_episodes, mut excluded) = (0, 0, 0, 0);
    let (mut steps, mut hard_steps) = (0usize, 0usize);
    for r in variant {
        let ok =
            *base_success
                .get(r.episode_id.as_str())
                .ok_or_else(|| ReportError::MissingInBase {
                    episode_id: r.episode_id.clone(),
                    variant: "variant",
                })?;
        let hard = !ok;
        hard_episodes += hard as usize;
        let decided = decision_steps(r);
        let counted = decided.len().saturating_sub(first_step);
        steps += counted;
        hard_steps += if hard { counted } else { 0 };
        for (i, s) in decided.into_iter().enumerate() {
            if s.mode.is_none() {
                continue;
            }
            if i < first_step {
                excluded += 1;
                continue;
            }
            triggers += 1;
            bins[i / bin].0 += 1;
            if hard {
                in_hard += 1;
                bins[i / bin].1 += 1;
            }
        }
    }
    let share = |part: usize, whole: usize| (whole > 0).then(|| part as f64 / whole as f64);
    Ok(HardShare {
        overall: share(in_hard, triggers),
        triggers,
        in_hard,
        episodes: variant.len(),
        hard_episodes,
        chance: share(hard_steps, steps),
        by_step: bins
            .into_iter()
            .enumerate()
            .map(|(b, (t, h))| HardBin {
                step_start: b * bin,
                step_end: (b + 1) * bin,
                share: share(h, t),
                triggers: t,
                in_hard: h,
            })
            .collect(),
        first_step,
        excluded_triggers: excluded,
    })
}

/// Reasoning calls per decision step over the whole run (0 when there are no steps): the
/// rate the "random (matched rate)" baseline triggers at.
pub fn random_matched_rate(records: &[EpisodeRecord]) -> f64 {
    let calls: u64 = records
        .iter()
        .map(|r| r.total_reasoning_calls() as u64)
        .sum();
    let steps: usize = records.iter().map(|r| decision_steps(r).len()).sum();
    if steps == 0 {
        0.0
    } else {
        calls as f64 / steps as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use adanav_eval::{EpisodeMetrics, StepRecord};

    use ReasoningMode::*;

    /// A scored record with one step per `(entropy, mode)` pair.
    fn rec(id: &str, ok: bool, steps: &[(Option<f64>, Option<ReasoningMode>)]) -> EpisodeRecord {
        let mut calls = BTreeMap::new();
        for m in steps.iter().filter_map(|s| s.1) {
            *calls.entry(m).or_insert(0) += 1;
        }
        EpisodeRecord {
            episode_id: id.into(),
            steps: steps
                .iter()
                .map(|&(entropy, mode)| StepRecord {
                    entropy,
                    mode,
                    ..Default::default()
                })
                .collect(),
            metrics: Some(EpisodeMetrics {
                success: if ok { 1.0 } else { 0.0 },
                ..Default::default()
            }),
            reasoning_calls: calls,
            ..Default::default()
        }
    }

    fn three() -> Vec<EpisodeRecord> {
        vec![
            rec(
                "a",
                true,
                &[
                    (Some(1.0), Some(Description)),
                    (Some(0.5), None),
                    (Some(0.25), None),
                ],
            ),
            rec(
                "b",
                true,
                &[(Some(2.0), None), (None, Some(Summary)), (Some(0.75), None)],
            ),
            rec(
                "c",
                false,
                &[
                    (Some(3.0), Some(Description)),
                    (Some(2.0), Some(ErrorCorrection)),
                    (Some(2.5), None),
                    (Some(1.5), Some(ErrorCorrection)),
                ],
            ),
        ]
    }

    #[test]
    fn entropy_curves_have_exact_means() {
        let c = entropy_by_step(&three()).unwrap();
        assert_eq!((c.n_success, c.n_failure, c.skipped_steps), (2, 1, 1));
        let s: Vec<(usize, f64, usize)> = c
            .success
            .iter()
            .map(|s| (s.step, s.mean, s.count))
            .collect();
        assert_eq!(s, vec![(0, 1.5, 2), (1, 0.5, 1), (2, 0.5, 2)]);
        let f: Vec<(usize, f64, usize)> = c
            .failure
            .iter()
            .map(|s| (s.step, s.mean, s.count))
            .collect();
        assert_eq!(f, vec![(0, 3.0, 1), (1, 2.0, 1), (2, 2.5, 1), (3, 1.5, 1)]);
        assert_eq!(c.mean_success, Some(4.5 / 5.0));
        assert_eq!(c.mean_failure, Some(9.0 / 4.0));
        assert_eq!(entropy_by_step(&[]).unwrap().mean_success, None);
        // Two values x, y: sample sd |x - y| / sqrt(2), standard error |x - y| / 2.
        assert!((c.success[0].std_err - 0.5).abs() < 1e-12);
        assert!((c.success[2].std_err - 0.25).abs() < 1e-12);
        // One value: no standard error, no interval.
        assert!(c.success[1].std_err.is_nan() && c.success[1].ci95().lo.is_nan());
        assert!(c.failure.iter().all(|s| s.std_err.is_nan()));
    }

    #[test]
    fn entropy_standard_error_is_the_sample_sd_over_root_n() {
        // Step-0 entropies 1, 2, 3, 4, 5: mean 3, sample variance 10 / 4 = 2.5, standard
        // error sqrt(2.5 / 5) = sqrt(0.5); the band is 3 +- 1.96 sqrt(0.5).
        let r: Vec<EpisodeRecord> = (1..=5)
            .map(|i| rec(&i.to_string(), true, &[(Some(i as f64), None)]))
            .collect();
        let c = entropy_by_step(&r).unwrap();
        let s = c.success[0];
        assert_eq!((s.mean, s.count), (3.0, 5));
        assert!((s.std_err - 0.5f64.sqrt()).abs() < 1e-12);
        let i = s.ci95();
        assert!((i.lo - (3.0 - 1.959_963_984_540_054 * 0.5f64.sqrt())).abs() < 1e-12);
        assert!((i.hi + i.lo - 6.0).abs() < 1e-12);
        // Round trip, including the NaN standard error of a one-episode step.
        let c = entropy_by_step(&three()).unwrap();
        let back: EntropyCurves =
            serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back.success[0], c.success[0]);
        assert!(back.success[1].std_err.is_nan());
    }

    #[test]
    fn unscored_record_is_named() {
        let mut r = three();
        r[1].metrics = None;
        match entropy_by_step(&r) {
            Err(ReportError::Unscored { episode_id, .. }) => assert_eq!(episode_id, "b"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn histogram_is_dense_from_zero() {
        let mut r = three();
        r.push(rec("d", false, &[(Some(1.0), None)]));
        assert_eq!(
            reasoning_steps_histogram(&r),
            vec![(0, 1), (1, 2), (2, 0), (3, 1)]
        );
        assert!(reasoning_steps_histogram(&[]).is_empty());
    }

    #[test]
    fn modes_are_binned_by_step() {
        let bins = mode_by_step(&three(), 2).unwrap();
        assert_eq!(bins.len(), 2);
        assert_eq!(bins[0].step_start, 0);
        assert_eq!(bins[0].count(Description), 2);
        assert_eq!(bins[0].count(Summary), 1);
        assert_eq!(bins[0].count(ErrorCorrection), 1);
        assert_eq!((bins[0].total(), bins[0].decision_steps), (4, 6));
        assert_eq!(bins[1].step_start, 2);
        assert_eq!(bins[1].count(ErrorCorrection), 1);
        assert_eq!((bins[1].total(), bins[1].decision_steps), (1, 4));
        assert!(mode_by_step(&three(), 0).is_err());
    }

    /// Base fails "a" and "c": those are hard.
    fn base() -> Vec<EpisodeRecord> {
        vec![
            rec("a", false, &[(None, None)]),
            rec("b", true, &[(None, None)]),
            rec("c", false, &[(None, None)]),
        ]
    }

    #[test]
    fn hard_share_counts_triggers_in_base_failures_from_step_1() {
        let h = hard_trigger_share(&three(), &base(), 2).unwrap();
        // Triggers: a@0, b@1, c@0, c@1, c@3. Step 0 is left out (a@0, c@0); of b@1, c@1,
        // c@3, two are in hard episodes.
        assert_eq!(h.first_step, HARD_SHARE_FIRST_STEP);
        assert_eq!(h.excluded_triggers, 2);
        assert_eq!((h.triggers, h.in_hard, h.overall), (3, 2, Some(2.0 / 3.0)));
        assert_eq!((h.episodes, h.hard_episodes), (3, 2));
        // Steps from 1 on: a 2, b 2, c 3; in hard episodes a 2 + c 3.
        assert_eq!(h.chance, Some(5.0 / 7.0));
        assert_eq!(
            h.by_step,
            vec![
                HardBin {
                    step_start: 0,
                    step_end: 2,
                    share: Some(0.5),
                    triggers: 2,
                    in_hard: 1,
                },
                HardBin {
                    step_start: 2,
                    step_end: 4,
                    share: Some(1.0),
                    triggers: 1,
                    in_hard: 1,
                },
            ]
        );
        // Wilson intervals of the shares: 2 of 3 overall, 1 of 2 and 1 of 1 by bin.
        assert_eq!(h.overall_ci95(), Some(wilson(2, 3, Z95)));
        assert_eq!(h.by_step[0].ci95(), Some(wilson(1, 2, Z95)));
        let one = h.by_step[1].ci95().unwrap();
        assert!(one.hi == 1.0 && one.lo > 0.0 && one.lo < 0.3, "{one:?}");
        match hard_trigger_share(&three(), &base()[..2], 2) {
            Err(ReportError::MissingInBase { episode_id, .. }) => assert_eq!(episode_id, "c"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn hard_share_from_step_0_counts_every_trigger() {
        let h = hard_trigger_share_from(&three(), &base(), 2, 0).unwrap();
        // a@0, b@1, c@0, c@1, c@3 -> 4 of 5 in hard episodes; 7 of 10 steps.
        assert_eq!((h.triggers, h.in_hard, h.overall), (5, 4, Some(0.8)));
        assert_eq!((h.excluded_triggers, h.chance), (0, Some(7.0 / 10.0)));
        let bins: Vec<(usize, usize)> = h.by_step.iter().map(|b| (b.triggers, b.in_hard)).collect();
        assert_eq!(bins, vec![(4, 3), (1, 1)]);
        // Only step-0 triggers: none counted from step 1, no share, no interval.
        let only0 = vec![rec(
            "a",
            true,
            &[(Some(1.0), Some(Description)), (Some(1.0), None)],
        )];
        let h = hard_trigger_share(&only0, &base(), 2).unwrap();
        assert_eq!((h.triggers, h.excluded_triggers, h.overall), (0, 1, None));
        assert_eq!((h.overall_ci95(), h.by_step[0].ci95()), (None, None));
        assert_eq!(h.chance, Some(1.0));
    }

    #[test]
    fn matched_rate_is_calls_per_step() {
        assert_eq!(random_matched_rate(&three()), 5.0 / 10.0);
        assert_eq!(random_matched_rate(&[]), 0.0);
    }
}
