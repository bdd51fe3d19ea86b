//! The result of a scoring run: a plain-text table and JSON files, written atomically.
//!
//! `metrics.json` holds the settings (aggregation mode, DTW variant, distance kind,
//! success distance, missing-trajectory policy), the episode counts, the missing and
//! start-mismatch lists, the aggregate over all episodes and over those with a trajectory,
//! and every episode's metrics in episodes-file order. `records.jsonl` holds one full
//! [`EpisodeRecord`] per line. Non-finite values are written as `"inf"` / `"nan"` strings.

use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::aggregate::{Aggregate, Aggregation, MetricMean};
use crate::distance::DistanceKind;
use crate::dtw::DtwVariant;
use crate::error::{EvalError, Result};
use crate::missing::MissingPolicy;
use crate::record::{EpisodeMetrics, EpisodeRecord};

/// A trajectory whose first entry is not at the episode's start position.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StartMismatch {
    /// The episode id.
    pub episode_id: String,
    /// Distance between the trajectory's entry 0 and the episode's `start_position`, metres.
    pub distance: f64,
}

/// Everything a scoring run produced.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoreReport {
    /// Averaging mode.
    pub aggregation: Aggregation,
    /// DTW used by nDTW.
    pub dtw: DtwVariant,
    /// Distance-to-goal kind.
    pub distance: DistanceKind,
    /// Success distance, metres.
    pub success_distance: f64,
    /// How episodes without a trajectory were handled.
    pub missing_policy: MissingPolicy,
    /// Episodes in the episodes file (all of them are in [`Self::aggregate`]).
    pub episodes: usize,
    /// Episodes that had a trajectory.
    pub with_trajectory: usize,
    /// Ids of episodes without a trajectory, in file order (scored at the reset position).
    pub missing: Vec<String>,
    /// Trajectories that do not start at the episode's start.
    pub start_mismatch: Vec<StartMismatch>,
    /// Means over all episodes.
    pub aggregate: Aggregate,
    /// Means over the episodes with a trajectory only.
    pub aggregate_with_trajectory: Aggregate,
    /// One record per episode, in file order.
    pub records: Vec<EpisodeRecord>,
}

#[derive(Serialize)]
struct MetricsJson<'a> {
    aggregation: Aggregation,
    dtw: DtwVariant,
    distance: DistanceKind,
    success_distance: f64,
    episodes: usize,
    with_trajectory: usize,
    missing: MissingJson<'a>,
    start_mismatch: &'a [StartMismatch],
    aggregate: &'a Aggregate,
    aggregate_with_trajectory: &'a Aggregate,
    per_episode: Vec<PerEpisode<'a>>,
}

#[derive(Serialize)]
struct MissingJson<'a> {
    count: usize,
    policy: MissingPolicy,
    scored_as: &'static str,
    episode_ids: &'a [String],
}

#[derive(Serialize)]
struct PerEpisode<'a> {
    episode_id: &'a str,
    #[serde(flatten)]
    metrics: &'a EpisodeMetrics,
}

fn ser_err(what: &'static str) -> impl FnOnce(serde_json::Error) -> EvalError {
    move |source| EvalError::Serialize { what, source }
}

impl ScoreReport {
    /// `metrics.json` content (pretty-printed, deterministic).
    pub fn metrics_json(&self) -> Result<String> {
        let per_episode = self
            .records
            .iter()
            .filter_map(|r| {
                r.metrics.as_ref().map(|m| PerEpisode {
                    episode_id: &r.episode_id,
                    metrics: m,
                })
            })
            .collect();
        let j = MetricsJson {
            aggregation: self.aggregation,
            dtw: self.dtw,
            distance: self.distance,
            success_distance: self.success_distance,
            episodes: self.episodes,
            with_trajectory: self.with_trajectory,
            missing: MissingJson {
                count: self.missing.len(),
                policy: self.missing_policy,
                scored_as: "agent stayed at the reset position without STOP (SR = SPL = 0)",
                episode_ids: &self.missing,
            },
            start_mismatch: &self.start_mismatch,
            aggregate: &self.aggregate,
            aggregate_with_trajectory: &self.aggregate_with_trajectory,
            per_episode,
        };
        serde_json::to_string_pretty(&j).map_err(ser_err("metrics.json"))
    }

    /// `records.jsonl` content: one JSON object per line.
    pub fn records_jsonl(&self) -> Result<String> {
        let mut out = String::new();
        for r in &self.records {
            out.push_str(&serde_json::to_string(r).map_err(ser_err("records.jsonl"))?);
            out.push('\n');
        }
        Ok(out)
    }

    /// Write `dir/metrics.json` and `dir/records.jsonl` atomically (creates `dir`).
    pub fn write(&self, dir: &Path) -> Result<()> {
        adanav_sim::write_atomic(&dir.join("metrics.json"), self.metrics_json()?.as_bytes())?;
        adanav_sim::write_atomic(&dir.join("records.jsonl"), self.records_jsonl()?.as_bytes())?;
        Ok(())
    }

    /// The plain-text table: one header line of settings, then the metric rows.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "aggregation {} | dtw {} | distance {} | success distance {} m",
            self.aggregation.name(),
            self.dtw.name(),
            self.distance.name(),
            self.success_distance
        );
        let _ = writeln!(
            s,
            "episodes {} | with trajectory {} | missing {} (scored at reset, in the means) | start mismatch {}",
            self.episodes,
            self.with_trajectory,
            self.missing.len(),
            self.start_mismatch.len()
        );
        let a = &self.aggregate;
        let _ = writeln!(
            s,
            "{:<10} {:>10} {:>9} {:>9} {:>7}",
            "metric", "mean", "episodes", "nonfinite", "dropped"
        );
        let rows: [(&str, &MetricMean); 9] = [
            ("NE", &a.distance_to_goal),
            ("OS", &a.oracle_success),
            ("SR", &a.success),
            ("SPL", &a.spl),
            ("nDTW", &a.ndtw),
            ("SDTW", &a.sdtw),
            ("TL", &a.path_length),
            ("steps", &a.steps_taken),
            ("oracle NE", &a.oracle_distance_to_goal),
        ];
        for (name, m) in rows {
            let _ = writeln!(
                s,
                "{:<10} {:>10.4} {:>9} {:>9} {:>7}",
                name, m.mean, m.episodes, m.non_finite, m.dropped
            );
        }
        s
    }
}
