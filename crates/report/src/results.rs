//! The study's results tables, written as `results.json` (machine-readable, merged by later
//! runs) and `results.md` in the layout of the paper's Table 5 (NE, OS, SR, SPL, nDTW per
//! variant, plus reasoning cost columns: reasoning calls, reasoning tokens, decision steps
//! and wall time per episode).
//!
//! Every rate carries a 95 % interval: SR and OS the Wilson interval (from the rate and the
//! episode count, computed when rendering), SPL a seeded percentile bootstrap of the mean
//! ([`VariantResult::spl_interval`]). A [`Comparison`] of two rows' SR / OS / SPL shows the
//! paired bootstrap interval of the difference when the table has the matching
//! [`PairedRow`], and is judged against its target by that interval, not by the point
//! estimate alone.
//!
//! `adanav demo` writes a report with the main table; `adanav ablate` reads it back
//! ([`read_results_json`]), adds its tables ([`StudyReport::upsert_table`]) and writes both
//! files again ([`crate::markdown`] renders the Markdown). Metric means use
//! [`adanav_eval::aggregate()`]; non-finite values (VLN-CE's plain mean NE is inf when a goal
//! is unreachable) are written as the strings `"inf"` / `"nan"` in JSON.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::Path;

use adanav_eval::record::non_finite;
use adanav_eval::stats::{bootstrap_mean, wilson, Interval, BOOTSTRAP_RESAMPLES, Z95};
use adanav_eval::{aggregate, Aggregation, EpisodeMetrics, EpisodeRecord, ReasoningMode};
use serde::{Deserialize, Serialize};

use crate::error::{ReportError, Result};

/// File name of the JSON report in a run directory.
pub const RESULTS_JSON: &str = "results.json";

/// Seed of the SPL bootstrap of every row ([`VariantResult::spl_interval`]): fixed, so a
/// row's interval depends only on its episodes.
pub const SPL_BOOTSTRAP_SEED: u64 = 0x5b1_2025;

/// One row of a results table: one agent variant evaluated on a set of episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VariantResult {
    /// Short name shown in the table (e.g. "AdaNav", "base", "every step").
    pub name: String,
    /// What the variant is (trigger policy, modes, settings).
    pub description: String,
    /// Averaging mode of the metric means.
    pub aggregation: Aggregation,
    /// Episodes evaluated.
    pub episodes: usize,
    /// NE: mean navigation error, metres.
    #[serde(with = "non_finite")]
    pub ne: f64,
    /// OS: oracle success rate, fraction.
    #[serde(with = "non_finite")]
    pub os: f64,
    /// SR: success rate, fraction.
    #[serde(with = "non_finite")]
    pub sr: f64,
    /// SPL, fraction.
    #[serde(with = "non_finite")]
    pub spl: f64,
    /// 95 % percentile bootstrap interval of the mean SPL, fraction
    /// ([`adanav_eval::stats::bootstrap_mean`], [`BOOTSTRAP_RESAMPLES`] resamples, seed
    /// [`SPL_BOOTSTRAP_SEED`]) over the per-episode SPL values as the aggregation counts them
    /// (VLN-CE: as they are; NaVid: non-finite as 0; NaVILA: non-finite left out). `None`
    /// when the mean is not finite, and in results written before the interval existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spl_interval: Option<Interval>,
    /// nDTW, fraction.
    #[serde(with = "non_finite")]
    pub ndtw: f64,
    /// Reasoning calls per episode.
    pub reasoning_calls_per_episode: f64,
    /// Reasoning tokens decoded per episode.
    pub reasoning_tokens_per_episode: f64,
    /// Decision steps (model decisions) per episode.
    pub decision_steps_per_episode: f64,
    /// Wall time per episode, milliseconds.
    pub wall_ms_per_episode: f64,
    /// Reasoning calls per episode by mode (every mode listed, 0 when never used).
    pub calls_by_mode: BTreeMap<ReasoningMode, f64>,
}

impl VariantResult {
    /// Summarise scored `records` with the VLN-CE aggregation (the default).
    pub fn from_records(
        name: &str,
        description: &str,
        records: &[EpisodeRecord],
    ) -> Result<VariantResult> {
        Self::from_records_with(name, description, records, Aggregation::default())
    }

    /// Summarise scored `records` with the given metric aggregation. Every record must be
    /// scored and there must be at least one.
    pub fn from_records_with(
        name: &str,
        description: &str,
        records: &[EpisodeRecord],
        mode: Aggregation,
    ) -> Result<VariantResult> {
        if records.is_empty() {
            return Err(ReportError::Invalid {
                what: "variant records",
                problem: format!("variant {name:?} has no episodes; evaluate it first"),
            });
        }
        let metrics: Vec<EpisodeMetrics> = records
            .iter()
            .map(|r| {
                r.metrics.ok_or_else(|| ReportError::Unscored {
                    episode_id: r.episode_id.clone(),
                    what: "the results table",
                })
            })
            .collect::<Result<_>>()?;
        let agg = aggregate(&metrics, mode);
        let spl_values: Vec<f64> = match mode {
            Aggregation::Vlnce => metrics.iter().map(|m| m.spl).collect(),
            Aggregation::Navid => metrics
                .iter()
                .map(|m| if m.spl.is_finite() { m.spl } else { 0.0 })
                .collect(),
            Aggregation::Navila => metrics
                .iter()
                .map(|m| m.spl)
                .filter(|v| v.is_finite())
                .collect(),
        };
        let spl_interval = Some(bootstrap_mean(
            &spl_values,
            BOOTSTRAP_RESAMPLES,
            SPL_BOOTSTRAP_SEED,
        ))
        .filter(|i| i.estimate.is_finite() && i.lo.is_finite() && i.hi.is_finite());
        let n = records.len() as f64;
        let mean = |f: &dyn Fn(&EpisodeRecord) -> f64| records.iter().map(f).sum::<f64>() / n;
        let calls_by_mode = ReasoningMode::ALL
            .iter()
            .map(|&m| {
                let per = mean(&|r| r.reasoning_calls.get(&m).copied().unwrap_or(0) as f64);
                (m, per)
            })
            .collect();
        Ok(VariantResult {
            name: name.to_string(),
            description: description.to_string(),
            aggregation: mode,
            episodes: records.len(),
            ne: agg.distance_to_goal.mean,
            os: agg.oracle_success.mean,
            sr: agg.success.mean,
            spl: agg.spl.mean,
            spl_interval,
            ndtw: agg.ndtw.mean,
            reasoning_calls_per_episode: mean(&|r| r.total_reasoning_calls() as f64),
            reasoning_tokens_per_episode: mean(&|r| r.reasoning_tokens as f64),
            decision_steps_per_episode: mean(&|r| crate::analytics::decision_steps(r).len() as f64),
            wall_ms_per_episode: mean(&|r| r.wall_ms),
            calls_by_mode,
        })
    }

    /// The value of one metric (fractions for OS / SR / SPL / nDTW, metres for NE).
    pub fn metric(&self, m: Metric) -> f64 {
        match m {
            Metric::Ne => self.ne,
            Metric::Os => self.os,
            Metric::Sr => self.sr,
            Metric::Spl => self.spl,
            Metric::Ndtw => self.ndtw,
        }
    }
}

/// A metric column of the results table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Metric {
    /// Navigation error, metres (lower is better).
    Ne,
    /// Oracle success rate.
    Os,
    /// Success rate.
    Sr,
    /// Success weighted by path length.
    Spl,
    /// Normalised dynamic time warping.
    Ndtw,
}

impl Metric {
    /// Column name as in the paper.
    pub fn label(self) -> &'static str {
        match self {
            Metric::Ne => "NE",
            Metric::Os => "OS",
            Metric::Sr => "SR",
            Metric::Spl => "SPL",
            Metric::Ndtw => "nDTW",
        }
    }

    /// Whether smaller values are better (only NE).
    pub fn lower_is_better(self) -> bool {
        self == Metric::Ne
    }
}

/// A reproduced claim checked against the paper: e.g. "AdaNav SR vs base: +11.2 [+8.1,
/// +14.3] points (paired bootstrap 95 % over 1000 episodes; paper: +10.7; target >= +10.0:
/// met)".
///
/// With an [`interval`](Comparison::interval) the target is judged by it: met when the
/// whole interval meets the target, missed when the whole interval misses it, and neither
/// (`met: None`, rendered "not distinguishable from the target") when it contains the
/// threshold. Without one the point estimate decides and the line says so.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// What is compared.
    pub what: String,
    /// Our value (NaN when it could not be computed).
    #[serde(with = "non_finite")]
    pub value: f64,
    /// Unit of `value` and `paper` (e.g. "points", "m", "x").
    pub unit: String,
    /// The paper's value, if it reports one.
    #[serde(default, with = "non_finite::option")]
    pub paper: Option<f64>,
    /// The target, as text (e.g. ">= +10.0").
    #[serde(default)]
    pub target: Option<String>,
    /// Whether the target is met (`None` when there is no target, or when the interval
    /// contains the threshold).
    #[serde(default)]
    pub met: Option<bool>,
    /// The 95 % interval of `value`, in its unit, and how it was obtained.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interval: Option<ValueInterval>,
    /// For a difference of two rows ([`Comparison::delta`]): which rows, metric and
    /// threshold, so that [`Comparison::with_paired`] can attach the paired interval.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_of: Option<DeltaOf>,
}

/// The 95 % interval of a [`Comparison`]'s value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValueInterval {
    /// The interval, in the comparison's unit (its estimate may differ from the
    /// comparison's value when it was computed on a subset, e.g. the paired episodes).
    pub interval: Interval,
    /// How it was obtained (e.g. "paired bootstrap 95 % over 1000 episodes").
    pub method: String,
}

/// The rows and threshold behind a difference built by [`Comparison::delta`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeltaOf {
    /// The variant's row name.
    pub variant: String,
    /// The reference row's name.
    pub against: String,
    /// The metric differenced.
    pub metric: Metric,
    /// The target threshold in the comparison's unit (`None` without a target).
    #[serde(default, with = "non_finite::option")]
    pub threshold: Option<f64>,
}

/// The verdict on `threshold`: by the interval when there is one (whole interval on the
/// good side: met; whole interval on the bad side: missed; else `None`), else by `value`.
fn judge(
    value: f64,
    interval: Option<&Interval>,
    threshold: f64,
    lower_is_better: bool,
) -> Option<bool> {
    let good = |v: f64| {
        if lower_is_better {
            v <= threshold
        } else {
            v >= threshold
        }
    };
    match interval {
        Some(i) if i.lo.is_finite() && i.hi.is_finite() => {
            let (near, far) = if lower_is_better {
                (i.hi, i.lo)
            } else {
                (i.lo, i.hi)
            };
            if good(near) {
                Some(true)
            } else if !good(far) {
                Some(false)
            } else {
                None
            }
        }
        _ => value.is_finite().then(|| good(value)),
    }
}

impl Comparison {
    /// The difference `variant - base` in `metric`, in points (x100) for fraction metrics and
    /// metres for NE, judged against `target`: at least `target` for higher-is-better
    /// metrics, at most `target` for NE. Without an interval the point estimate decides;
    /// [`Comparison::with_paired`] (done by [`StudyReport::upsert_table`] and when rendering)
    /// attaches the paired interval of a matching [`PairedRow`] and judges by it.
    pub fn delta(
        what: impl Into<String>,
        metric: Metric,
        variant: &VariantResult,
        base: &VariantResult,
        paper: Option<f64>,
        target: Option<f64>,
    ) -> Comparison {
        let (scale, unit) = if metric == Metric::Ne {
            (1.0, "m")
        } else {
            (100.0, "points")
        };
        let value = (variant.metric(metric) - base.metric(metric)) * scale;
        let target_text = target.map(|t| {
            if metric.lower_is_better() {
                format!("<= {t:+.1}")
            } else {
                format!(">= {t:+.1}")
            }
        });
        Comparison {
            what: what.into(),
            value,
            unit: unit.to_string(),
            paper,
            target: target_text,
            met: target.and_then(|t| judge(value, None, t, metric.lower_is_better())),
            interval: None,
            delta_of: Some(DeltaOf {
                variant: variant.name.clone(),
                against: base.name.clone(),
                metric,
                threshold: target,
            }),
        }
    }

    /// [`Comparison::delta`] with the paired interval from `paired` attached
    /// ([`Comparison::with_paired`]).
    #[allow(clippy::too_many_arguments)]
    pub fn delta_paired(
        what: impl Into<String>,
        metric: Metric,
        variant: &VariantResult,
        base: &VariantResult,
        paired: &[PairedRow],
        paper: Option<f64>,
        target: Option<f64>,
    ) -> Comparison {
        Comparison::delta(what, metric, variant, base, paper, target).with_paired(paired)
    }

    /// An absolute value with a target given as text and a verdict decided by the caller
    /// (no interval): what a struct literal with the first six fields wrote.
    pub fn absolute(
        what: impl Into<String>,
        value: f64,
        unit: impl Into<String>,
        paper: Option<f64>,
        target: Option<String>,
        met: Option<bool>,
    ) -> Comparison {
        Comparison {
            what: what.into(),
            value,
            unit: unit.into(),
            paper,
            target,
            met,
            interval: None,
            delta_of: None,
        }
    }

    /// A share `part / whole` in percent with its 95 % Wilson interval, judged against
    /// `at_least` percent (if given) by that interval. NaN value and no interval when
    /// `whole` is 0.
    pub fn share(
        what: impl Into<String>,
        part: usize,
        whole: usize,
        paper: Option<f64>,
        at_least: Option<f64>,
    ) -> Comparison {
        let (value, interval) = if whole == 0 {
            (f64::NAN, None)
        } else {
            let w = wilson(part as u64, whole as u64, Z95).scaled(100.0);
            let method = format!("Wilson 95 %, {part} of {whole}");
            (
                w.estimate,
                Some(ValueInterval {
                    interval: w,
                    method,
                }),
            )
        };
        Comparison {
            what: what.into(),
            value,
            unit: "%".to_string(),
            paper,
            target: at_least.map(|t| format!(">= {t:.1}")),
            met: at_least
                .and_then(|t| judge(value, interval.as_ref().map(|v| &v.interval), t, false)),
            interval,
            delta_of: None,
        }
    }

    /// Attach the paired bootstrap interval of the [`PairedRow`] in `paired` that compares
    /// this difference's variant against its reference row, and judge the target by it.
    /// Only differences of SR, OS and SPL have one ([`adanav_eval::stats::compare`]); other
    /// comparisons, and those without a matching row, are returned unchanged.
    pub fn with_paired(mut self, paired: &[PairedRow]) -> Comparison {
        let Some(d) = &self.delta_of else {
            return self;
        };
        let Some(p) = paired
            .iter()
            .find(|p| p.variant == d.variant && p.against == d.against)
        else {
            return self;
        };
        let diff = match d.metric {
            Metric::Sr => p.stats.sr_diff,
            Metric::Os => p.stats.os_diff,
            Metric::Spl => p.stats.spl_diff,
            Metric::Ne | Metric::Ndtw => return self,
        };
        let interval = diff.scaled(100.0);
        let mut method = format!("paired bootstrap 95 % over {} episodes", p.stats.episodes);
        if (interval.estimate - self.value).abs() > 0.05 {
            let _ = write!(method, ", paired estimate {:+.1}", interval.estimate);
        }
        if let Some(t) = d.threshold {
            self.met = judge(self.value, Some(&interval), t, d.metric.lower_is_better());
        }
        self.interval = Some(ValueInterval { interval, method });
        self
    }

    /// One Markdown list line (without the leading "- ").
    pub fn render(&self) -> String {
        // Differences carry a sign; absolute values (calls, shares) do not.
        let signed = self.unit == "points" || self.unit == "m";
        let num = |v: f64| {
            if v.is_finite() && signed {
                format!("{v:+.1}")
            } else if v.is_finite() {
                format!("{v:.1}")
            } else {
                "n/a".to_string()
            }
        };
        let mut extra = Vec::new();
        let mut value = num(self.value);
        if let Some(v) = &self.interval {
            let _ = write!(value, " [{}, {}]", num(v.interval.lo), num(v.interval.hi));
            extra.push(v.method.clone());
        }
        if let Some(p) = self.paper {
            extra.push(format!("paper: {}", num(p)));
        }
        if let Some(t) = &self.target {
            let verdict = match (self.met, &self.interval) {
                (Some(true), Some(_)) => "met",
                (Some(false), Some(_)) => "missed",
                (None, Some(_)) => "not distinguishable from the target",
                (Some(true), None) => "met (point estimate, no interval)",
                (Some(false), None) => "missed (point estimate, no interval)",
                (None, None) => "not judged",
            };
            extra.push(format!("target {t}: {verdict}"));
        }
        let mut s = format!("{}: {} {}", self.what, value, self.unit);
        if !extra.is_empty() {
            let _ = write!(s, " ({})", extra.join("; "));
        }
        s
    }
}

/// One results table of the study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table {
    /// Stable id ("main", "modes", "tau_delta", "sigma", "cross_dataset", ...).
    pub id: String,
    /// Heading.
    pub title: String,
    /// What the table shows (episode counts are appended when written).
    pub caption: String,
    /// One row per variant.
    pub rows: Vec<VariantResult>,
    /// Claims checked against the paper.
    #[serde(default)]
    pub comparisons: Vec<Comparison>,
    /// Rows compared episode by episode against a reference row (intervals and tests).
    #[serde(default)]
    pub paired: Vec<PairedRow>,
}

impl Table {
    /// Attach to each comparison the paired interval of this table's matching
    /// [`PairedRow`] ([`Comparison::with_paired`]).
    pub fn attach_paired_intervals(&mut self) {
        self.comparisons = std::mem::take(&mut self.comparisons)
            .into_iter()
            .map(|c| c.with_paired(&self.paired))
            .collect();
    }
}

/// One variant against a reference variant on the same episodes
/// ([`adanav_eval::stats::compare`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairedRow {
    /// The variant's name.
    pub variant: String,
    /// The reference row's name.
    pub against: String,
    /// Intervals and tests.
    pub stats: adanav_eval::stats::PairedComparison,
}

impl PairedRow {
    /// `variant` against `against`, paired on the episodes both scored (in `against`'s
    /// order); `None` when they share none. The bootstrap draws from `seed`.
    pub fn of(
        variant: (&str, &[EpisodeRecord]),
        against: (&str, &[EpisodeRecord]),
        seed: u64,
    ) -> Option<PairedRow> {
        use adanav_eval::stats::{compare, Outcomes, BOOTSTRAP_RESAMPLES};
        let v: HashMap<&str, &EpisodeMetrics> = variant
            .1
            .iter()
            .filter_map(|r| r.metrics.as_ref().map(|m| (r.episode_id.as_str(), m)))
            .collect();
        let (mut a, mut b) = (Outcomes::default(), Outcomes::default());
        for r in against.1 {
            let (Some(ma), Some(mb)) = (r.metrics.as_ref(), v.get(r.episode_id.as_str())) else {
                continue;
            };
            a.push(ma);
            b.push(mb);
        }
        if a.is_empty() {
            return None;
        }
        Some(PairedRow {
            variant: variant.0.to_string(),
            against: against.0.to_string(),
            stats: compare(&a, &b, BOOTSTRAP_RESAMPLES, seed),
        })
    }
}

/// A plot or animation shown in the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlotRef {
    /// File path relative to the report's directory (e.g. "plots/entropy_by_step.png").
    pub file: String,
    /// Heading.
    pub title: String,
    /// What it shows.
    pub caption: String,
}

/// The whole study report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudyReport {
    /// Report title.
    pub title: String,
    /// Root seed of the runs.
    pub seed: u64,
    /// The resolved config the runs used.
    pub config: serde_json::Value,
    /// Dataset name (e.g. "gen-r2r").
    pub dataset: String,
    /// Split evaluated.
    pub split: String,
    /// Results tables, in display order.
    pub tables: Vec<Table>,
    /// Plots and animations, in display order.
    #[serde(default)]
    pub plots: Vec<PlotRef>,
}

impl StudyReport {
    /// Add `table`, replacing the table with the same id in place (else appending); its
    /// comparisons get the intervals of its paired rows ([`Table::attach_paired_intervals`]).
    pub fn upsert_table(&mut self, mut table: Table) {
        table.attach_paired_intervals();
        match self.tables.iter_mut().find(|t| t.id == table.id) {
            Some(t) => *t = table,
            None => self.tables.push(table),
        }
    }

    /// Add `plot`, replacing the entry with the same file in place (else appending).
    pub fn upsert_plot(&mut self, plot: PlotRef) {
        match self.plots.iter_mut().find(|p| p.file == plot.file) {
            Some(p) => *p = plot,
            None => self.plots.push(plot),
        }
    }

    /// The table with `id`.
    pub fn table(&self, id: &str) -> Option<&Table> {
        self.tables.iter().find(|t| t.id == id)
    }
}

pub(crate) fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    adanav_sim::write_atomic(path, bytes).map_err(|e| ReportError::sim("writing the report", e))
}

/// Write `dir/results.json` atomically.
pub fn write_results_json(dir: &Path, report: &StudyReport) -> Result<()> {
    let path = dir.join(RESULTS_JSON);
    let mut text = serde_json::to_string_pretty(report).map_err(|e| ReportError::Json {
        path: path.clone(),
        detail: e.to_string(),
    })?;
    text.push('\n');
    write(&path, text.as_bytes())
}

/// Read `dir/results.json`.
pub fn read_results_json(dir: &Path) -> Result<StudyReport> {
    let path = dir.join(RESULTS_JSON);
    let text = std::fs::read_to_string(&path).map_err(|source| ReportError::Read {
        path: path.clone(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| ReportError::Json {
        path,
        detail: format!("{e}; delete the file or rerun `adanav demo` to rewrite it"),
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use adanav_eval::StepRecord;

    pub(crate) fn rec(id: &str, success: f64, ne: f64, calls: u32) -> EpisodeRecord {
        EpisodeRecord {
            episode_id: id.into(),
            steps: vec![StepRecord::default(); 4],
            metrics: Some(EpisodeMetrics {
                distance_to_goal: ne,
                success,
                oracle_success: 1.0,
                spl: 0.5 * success,
                ndtw: 0.6,
                ..Default::default()
            }),
            reasoning_calls: [(ReasoningMode::Summary, calls)].into_iter().collect(),
            reasoning_tokens: 20 * calls as u64,
            wall_ms: 100.0,
            ..Default::default()
        }
    }

    pub(crate) fn report() -> StudyReport {
        let ada = VariantResult::from_records(
            "AdaNav",
            "learned trigger",
            &[rec("1", 1.0, 1.0, 2), rec("2", 1.0, 2.0, 0)],
        )
        .unwrap();
        let base = VariantResult::from_records(
            "base",
            "no reasoning",
            &[rec("1", 1.0, 1.0, 0), rec("2", 0.0, 6.0, 0)],
        )
        .unwrap();
        let cmp = Comparison::delta(
            "AdaNav SR vs base",
            Metric::Sr,
            &ada,
            &base,
            Some(10.7),
            Some(10.0),
        );
        StudyReport {
            title: "AdaNav study".into(),
            seed: 7,
            config: serde_json::json!({"seed": 7}),
            dataset: "gen".into(),
            split: "val_unseen".into(),
            tables: vec![Table {
                id: "main".into(),
                title: "Main results".into(),
                caption: "Table 5 layout.".into(),
                rows: vec![base, ada],
                comparisons: vec![cmp],
                paired: Vec::new(),
            }],
            plots: vec![PlotRef {
                file: "entropy_by_step.png".into(),
                title: "Entropy".into(),
                caption: "Fig. 3".into(),
            }],
        }
    }

    #[test]
    fn variant_means_are_exact() {
        let r = report();
        let ada = &r.tables[0].rows[1];
        assert_eq!((ada.episodes, ada.ne, ada.sr, ada.spl), (2, 1.5, 1.0, 0.5));
        assert_eq!(ada.reasoning_calls_per_episode, 1.0);
        assert_eq!(ada.reasoning_tokens_per_episode, 20.0);
        assert_eq!(ada.decision_steps_per_episode, 4.0);
        assert_eq!(ada.calls_by_mode[&ReasoningMode::Summary], 1.0);
        assert_eq!(ada.calls_by_mode[&ReasoningMode::Generic], 0.0);
        let c = &r.tables[0].comparisons[0];
        assert_eq!((c.value, c.met), (50.0, Some(true)));
        assert_eq!(
            c.render(),
            "AdaNav SR vs base: +50.0 points (paper: +10.7; target >= +10.0: met (point \
             estimate, no interval))"
        );
        // SPL: AdaNav 0.5, 0.5 (every resample 0.5); base 0.5, 0: resample means 0, 0.25,
        // 0.5 with probabilities 1/4, 1/2, 1/4, so the 2.5 % / 97.5 % ends are 0 and 0.5.
        let point = ada.spl_interval.unwrap();
        assert_eq!((point.estimate, point.lo, point.hi), (0.5, 0.5, 0.5));
        let base = r.tables[0].rows[0].spl_interval.unwrap();
        assert_eq!((base.estimate, base.lo, base.hi), (0.25, 0.0, 0.5));
        assert!(VariantResult::from_records("x", "", &[]).is_err());
        let mut unscored = rec("u", 1.0, 1.0, 0);
        unscored.metrics = None;
        match VariantResult::from_records("x", "", &[unscored]) {
            Err(ReportError::Unscored { episode_id, .. }) => assert_eq!(episode_id, "u"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn json_round_trips_and_tables_merge() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = report();
        r.tables[0].rows[0].ne = f64::INFINITY;
        r.tables[0].rows[0].spl = f64::NAN;
        write_results_json(dir.path(), &r).unwrap();
        let mut back = read_results_json(dir.path()).unwrap();
        assert_eq!(back.tables[0].rows[0].ne, f64::INFINITY);
        assert!(back.tables[0].rows[0].spl.is_nan());
        // NaN != NaN: compare everything else.
        let (mut a, mut b) = (r.clone(), back.clone());
        a.tables[0].rows[0].spl = 0.0;
        b.tables[0].rows[0].spl = 0.0;
        assert_eq!(a, b);

        let mut modes = back.tables[0].clone();
        modes.id = "modes".into();
        back.upsert_table(modes);
        let mut main = back.tables[0].clone();
        main.title = "Main (rerun)".into();
        back.upsert_table(main);
        let ids: Vec<&str> = back.tables.iter().map(|t| t.id.as_str()).collect();
        assert_eq!(ids, ["main", "modes"]);
        assert_eq!(back.table("main").unwrap().title, "Main (rerun)");

        std::fs::write(dir.path().join(RESULTS_JSON), "{").unwrap();
        assert!(matches!(
            read_results_json(dir.path()),
            Err(ReportError::Json { .. })
        ));
    }

    #[test]
    fn spl_interval_follows_the_aggregation_and_old_files_load() {
        let mut recs: Vec<EpisodeRecord> = (0..40)
            .map(|i| rec(&i.to_string(), (i % 2) as f64, 1.0, 0))
            .collect();
        recs[0].metrics.as_mut().unwrap().spl = f64::NAN;
        // VLN-CE: a NaN SPL makes the mean NaN: no interval.
        let v = VariantResult::from_records("v", "", &recs).unwrap();
        assert!(v.spl.is_nan() && v.spl_interval.is_none());
        // NaVid counts it as 0 (episode 0 has SPL 0 anyway): 20 of 40 at 0.5.
        let d = VariantResult::from_records_with("v", "", &recs, Aggregation::Navid).unwrap();
        let i = d.spl_interval.unwrap();
        assert_eq!(i.estimate, d.spl);
        assert!(i.lo < 0.25 && 0.25 < i.hi, "{i:?}");
        // NaVILA drops it: the mean of 39 values, 20 of them 0.5.
        let l = VariantResult::from_records_with("v", "", &recs, Aggregation::Navila).unwrap();
        let i = l.spl_interval.unwrap();
        assert!((i.estimate - 10.0 / 39.0).abs() < 1e-12);
        // Deterministic: the seed is fixed.
        let again = VariantResult::from_records_with("w", "", &recs, Aggregation::Navid).unwrap();
        assert_eq!(again.spl_interval, d.spl_interval);

        // A results.json written before the SPL interval and the comparison intervals
        // existed still loads (no `spl_interval`, `interval`, `delta_of`).
        let r = report();
        let mut json = serde_json::to_value(&r).unwrap();
        for row in json["tables"][0]["rows"].as_array_mut().unwrap() {
            row.as_object_mut().unwrap().remove("spl_interval").unwrap();
        }
        let c = json["tables"][0]["comparisons"][0].as_object_mut().unwrap();
        c.remove("delta_of").unwrap();
        assert!(c.get("interval").is_none());
        let old: StudyReport = serde_json::from_value(json).unwrap();
        assert!(old.tables[0].rows.iter().all(|r| r.spl_interval.is_none()));
        assert_eq!(old.tables[0].comparisons[0].delta_of, None);
        assert_eq!(old.tables[0].comparisons[0].value, 50.0);
    }

    /// A table row pairing `variant` against `against` with the given SR difference
    /// interval (fractions).
    fn paired(variant: &str, against: &str, lo: f64, est: f64, hi: f64) -> PairedRow {
        use adanav_eval::stats::{McNemar, PairedComparison, SignTest};
        let i = Interval {
            estimate: est,
            lo,
            hi,
        };
        PairedRow {
            variant: variant.into(),
            against: against.into(),
            stats: PairedComparison {
                episodes: 1000,
                sr_a: i,
                sr_b: i,
                os_a: i,
                os_b: i,
                sr_diff: i,
                os_diff: i,
                spl_diff: i,
                mcnemar: McNemar {
                    a_only: 0,
                    b_only: 0,
                    z: 0.0,
                    p: 1.0,
                },
                spl_sign: SignTest {
                    a_higher: 0,
                    b_higher: 0,
                    ties: 0,
                    p: 1.0,
                },
            },
        }
    }

    /// Rows whose SR differs by `points` (AdaNav minus base).
    fn rows(points: f64) -> (VariantResult, VariantResult) {
        let r = report();
        let (mut base, mut ada) = (r.tables[0].rows[0].clone(), r.tables[0].rows[1].clone());
        base.sr = 0.4;
        ada.sr = 0.4 + points / 100.0;
        (ada, base)
    }

    #[test]
    fn a_target_is_judged_by_the_paired_interval() {
        let (ada, base) = rows(11.0);
        let delta = |p: &[PairedRow]| {
            Comparison::delta_paired(
                "AdaNav SR vs base",
                Metric::Sr,
                &ada,
                &base,
                p,
                Some(10.7),
                Some(10.0),
            )
        };
        // The interval [+8, +14] contains +10: the point estimate +11 meets the target but
        // the data cannot tell it from the threshold.
        let c = delta(&[paired("AdaNav", "base", 0.08, 0.11, 0.14)]);
        assert_eq!(c.met, None);
        assert_eq!(
            c.render(),
            "AdaNav SR vs base: +11.0 [+8.0, +14.0] points (paired bootstrap 95 % over 1000 \
             episodes; paper: +10.7; target >= +10.0: not distinguishable from the target)"
        );
        // Whole interval above: met; whole interval below: missed.
        let c = delta(&[paired("AdaNav", "base", 0.105, 0.11, 0.115)]);
        assert_eq!(c.met, Some(true));
        assert!(
            c.render().ends_with("target >= +10.0: met)"),
            "{}",
            c.render()
        );
        let c = delta(&[paired("AdaNav", "base", 0.07, 0.11, 0.095)]);
        assert_eq!(c.met, Some(false));
        // A paired estimate away from the row difference is named.
        let c = delta(&[paired("AdaNav", "base", 0.11, 0.13, 0.15)]);
        assert!(
            c.render().contains("paired estimate +13.0"),
            "{}",
            c.render()
        );
        // No matching row (other names, or reversed): the point estimate decides, and says so.
        for p in [
            paired("always", "base", 0.0, 0.0, 0.0),
            paired("base", "AdaNav", -0.14, -0.11, -0.08),
        ] {
            let c = delta(&[p]);
            assert_eq!((c.met, c.interval.is_none()), (Some(true), true));
        }
        // NE has no paired interval in PairedComparison: unchanged.
        let c = Comparison::delta_paired(
            "NE",
            Metric::Ne,
            &ada,
            &base,
            &[paired("AdaNav", "base", -1.0, 0.0, 1.0)],
            None,
            Some(0.0),
        );
        assert!(c.interval.is_none());
        // Lower is better: NE difference -2 m, target <= -1; an interval [-3, -0.5] is
        // undecided, [-3, -1.5] met, [-0.8, 0.2] missed.
        for ((lo, hi), want) in [
            ((-3.0, -0.5), None),
            ((-3.0, -1.5), Some(true)),
            ((-0.8, 0.2), Some(false)),
        ] {
            let i = Interval {
                estimate: -2.0,
                lo,
                hi,
            };
            assert_eq!(judge(-2.0, Some(&i), -1.0, true), want, "{lo} {hi}");
        }
        assert_eq!(judge(-2.0, None, -1.0, true), Some(true));
        assert_eq!(judge(f64::NAN, None, -1.0, true), None);
    }

    #[test]
    fn tables_attach_their_paired_intervals_on_upsert() {
        let (ada, base) = rows(11.0);
        let mut r = report();
        let mut t = r.tables[0].clone();
        t.comparisons = vec![
            Comparison::delta(
                "AdaNav SR vs base",
                Metric::Sr,
                &ada,
                &base,
                Some(10.7),
                Some(10.0),
            ),
            Comparison::absolute(
                "calls",
                2.0,
                "calls",
                Some(2.5),
                Some("<= 3".into()),
                Some(true),
            ),
        ];
        t.paired = vec![paired("AdaNav", "base", 0.08, 0.11, 0.14)];
        assert_eq!(t.comparisons[0].met, Some(true));
        r.upsert_table(t);
        let c = &r.tables[0].comparisons;
        assert_eq!(c[0].met, None);
        assert_eq!(c[0].interval.as_ref().unwrap().interval.lo, 8.0);
        assert_eq!(
            c[1].render(),
            "calls: 2.0 calls (paper: 2.5; target <= 3: met (point estimate, no interval))"
        );
        // Attaching twice changes nothing; the JSON round trip keeps the interval.
        let mut t = r.tables[0].clone();
        t.attach_paired_intervals();
        assert_eq!(&t, &r.tables[0]);
        let dir = tempfile::tempdir().unwrap();
        write_results_json(dir.path(), &r).unwrap();
        assert_eq!(read_results_json(dir.path()).unwrap(), r);
    }

    #[test]
    fn a_share_carries_its_wilson_interval() {
        // 71 of 100: Wilson [61.5, 78.9] contains 70: not distinguishable from ">= 70".
        let c = Comparison::share(
            "share of triggers in hard episodes",
            71,
            100,
            Some(71.0),
            Some(70.0),
        );
        let w = wilson(71, 100, Z95);
        let i = c.interval.as_ref().unwrap().interval;
        assert!((i.lo - 100.0 * w.lo).abs() < 1e-9 && (i.hi - 100.0 * w.hi).abs() < 1e-9);
        assert_eq!((c.value, c.met), (71.0, None));
        assert_eq!(
            c.render(),
            format!(
                "share of triggers in hard episodes: 71.0 [{:.1}, {:.1}] % (Wilson 95 %, 71 of \
                 100; paper: 71.0; target >= 70.0: not distinguishable from the target)",
                100.0 * w.lo,
                100.0 * w.hi
            )
        );
        // 800 of 1000: [77.4, 82.4], clear of 70.
        assert_eq!(
            Comparison::share("s", 800, 1000, None, Some(70.0)).met,
            Some(true)
        );
        assert_eq!(
            Comparison::share("s", 500, 1000, None, Some(70.0)).met,
            Some(false)
        );
        let none = Comparison::share("s", 0, 0, None, Some(70.0));
        assert!(none.value.is_nan() && none.met.is_none() && none.interval.is_none());
        assert_eq!(none.render(), "s: n/a % (target >= 70.0: not judged)");
    }
}
