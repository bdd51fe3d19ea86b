//! Scoring trajectories in VLN-CE's r2r inference format against an episodes file.
//!
//! Format (VLN-CE `base_il_trainer.py` `inference`, `INFERENCE.FORMAT: r2r`, entries from
//! `VLNCEInferenceEnv.get_info`): `{"<episode_id>": [{"position": [x, y, z], "heading": h,
//! "stop": bool}, ...]}`. Entry 0 is the state right after reset (stop is false); each
//! further entry is the state after one env step, so `steps_taken = len - 1`; the entry of
//! the STOP step has `stop: true` and is the last one. A trajectory that ends without STOP
//! ran out of steps (never a success).
//!
//! Scoring replays the measures: reset at entry 0's position, one update per further entry.
//! Bad input is a typed [`EvalError`] naming the episode: an empty trajectory, a non-finite
//! position or heading, STOP at the reset entry or before the last entry, a trajectory for
//! an episode id not in the episodes file, an episode with no gt entry. Episodes without a
//! trajectory are, by [`MissingPolicy`], either an error or scored as an agent that never
//! moved and never called STOP (reset position only: SR = SPL = SDTW = 0, NE = d0, OS =
//! 1[d0 < threshold], nDTW of the single start point); they stay in every mean and are
//! listed in the report.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use adanav_sim::{heading_from_quaternion, Episode, EpisodeFile, GtFile};

use crate::aggregate::{aggregate, Aggregation};
use crate::distance::{DistanceKind, EuclideanGoal, GoalDistance};
use crate::dtw::euclidean;
use crate::error::{EvalError, Result};
use crate::geodesic::GeodesicScenes;
use crate::measures::{EpisodeMeasures, MeasureConfig};
pub use crate::missing::MissingPolicy;
use crate::record::{non_finite, EpisodeRecord, StepRecord};
use crate::score_report::{ScoreReport, StartMismatch};

/// One entry of an r2r inference trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryEntry {
    /// Agent position, metres.
    pub position: [NonFinite; 3],
    /// Agent heading, radians (VLN-CE: `cartesian_to_polar(-hv[2], hv[0])[1]`).
    #[serde(default)]
    pub heading: NonFinite,
    /// Whether STOP has been called.
    pub stop: bool,
}

impl TrajectoryEntry {
    /// An entry from plain values.
    pub fn new(position: [f64; 3], heading: f64, stop: bool) -> Self {
        Self {
            position: position.map(NonFinite),
            heading: NonFinite(heading),
            stop,
        }
    }

    /// The position as numbers.
    pub fn pos(&self) -> [f64; 3] {
        self.position.map(|v| v.0)
    }
}

/// An `f64` that reads and writes non-finite values as strings (see [`non_finite`]), so a
/// NaN position is reported for its episode instead of failing the whole file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(transparent)]
pub struct NonFinite(#[serde(with = "non_finite")] pub f64);

/// A whole trajectories file: episode id -> entries.
pub type Trajectories = BTreeMap<String, Vec<TrajectoryEntry>>;

/// Settings of a scoring run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct ScoreConfig {
    /// Measure settings (success distance 3.0 m, fast DTW by default).
    pub measures: MeasureConfig,
    /// Distance to goal (default: geodesic on generated scenes).
    pub distance: DistanceKind,
    /// Averaging mode (default: VLN-CE).
    pub aggregation: Aggregation,
    /// Episodes without a trajectory (default: scored at the reset position and listed).
    pub missing: MissingPolicy,
}

/// A trajectory's start farther than this from the episode's start is listed in the
/// report (habitat stores positions as float32, so exact equality is not expected).
pub const START_TOLERANCE_M: f64 = 0.05;

/// How many ids an error message lists.
const LIST_IN_ERRORS: usize = 5;

/// Read the three files and score. `trajectories` may be `.json` or `.json.gz`.
pub fn score_files(
    episodes: &Path,
    gt: &Path,
    trajectories: &Path,
    config: &ScoreConfig,
) -> Result<ScoreReport> {
    let episodes = adanav_sim::read_episodes(episodes)?;
    let gt = adanav_sim::read_gt(gt)?;
    let trajectories = read_trajectories(trajectories)?;
    score(&episodes, &gt, &trajectories, config)
}

/// Read an r2r inference trajectories file. Python's `json.dump` spells non-finite floats
/// `NaN` / `Infinity`; those are accepted here and then rejected per episode by [`score`].
pub fn read_trajectories(path: &Path) -> Result<Trajectories> {
    let bytes = adanav_sim::episode::read_maybe_gz(path)?;
    let text = String::from_utf8(bytes).map_err(|e| EvalError::TrajectoryParse {
        path: path.to_path_buf(),
        detail: format!("not UTF-8: {e}"),
    })?;
    serde_json::from_str(&quote_python_non_finite(&text)).map_err(|e| EvalError::TrajectoryParse {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })
}

/// Turn bare `NaN`, `Infinity` and `-Infinity` tokens (outside strings) into strings.
fn quote_python_non_finite(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let (mut in_str, mut escaped) = (false, false);
    let mut rest = text;
    while let Some(c) = rest.chars().next() {
        if in_str {
            in_str = escaped || c != '"';
            escaped = !escaped && c == '\\';
        } else if c == '"' {
            in_str = true;
        } else {
            let token = ["-Infinity", "Infinity", "NaN"]
                .into_iter()
                .find(|t| rest.starts_with(t));
            if let Some(t) = token {
                out.push('"');
                out.push_str(t);
                out.push('"');
                rest = &rest[t.len()..];
                continue;
            }
        }
        out.push(c);
        rest = &rest[c.len_utf8()..];
    }
    out
}

/// Builds the distance-to-goal oracle of each episode (geodesic: with cached scenes).
enum Distances {
    Euclidean,
    Geodesic(Box<GeodesicScenes>),
}

impl Distances {
    fn new(kind: DistanceKind) -> Self {
        match kind {
            DistanceKind::Euclidean => Distances::Euclidean,
            DistanceKind::Geodesic => Distances::Geodesic(Box::default()),
        }
    }

    fn goal_distance(&mut self, ep: &Episode) -> Result<Box<dyn GoalDistance>> {
        match self {
            Distances::Euclidean => Ok(Box::new(EuclideanGoal::new(
                ep.goals.iter().map(|g| g.position).collect(),
            ))),
            Distances::Geodesic(scenes) => Ok(Box::new(scenes.goal_distance(ep)?)),
        }
    }
}

/// Score `trajectories` against `episodes` and `gt`.
pub fn score(
    episodes: &EpisodeFile,
    gt: &GtFile,
    trajectories: &Trajectories,
    config: &ScoreConfig,
) -> Result<ScoreReport> {
    config.measures.validate()?;
    let known: std::collections::HashSet<&str> = episodes
        .episodes
        .iter()
        .map(|e| e.episode_id.0.as_str())
        .collect();
    let unknown: Vec<String> = trajectories
        .keys()
        .filter(|k| !known.contains(k.as_str()))
        .cloned()
        .collect();
    if !unknown.is_empty() {
        return Err(EvalError::UnknownEpisodes {
            count: unknown.len(),
            first: unknown.into_iter().take(LIST_IN_ERRORS).collect(),
        });
    }
    let missing: Vec<String> = episodes
        .episodes
        .iter()
        .map(|e| e.episode_id.0.clone())
        .filter(|id| !trajectories.contains_key(id))
        .collect();
    if config.missing == MissingPolicy::Error && !missing.is_empty() {
        let mut first = missing.clone();
        first.sort();
        first.truncate(LIST_IN_ERRORS);
        return Err(EvalError::MissingTrajectories {
            count: missing.len(),
            first,
        });
    }

    let mut distances = Distances::new(config.distance);
    let mut records = Vec::with_capacity(episodes.episodes.len());
    let mut start_mismatch = Vec::new();
    for ep in &episodes.episodes {
        let id = &ep.episode_id.0;
        let reference = &gt
            .get(id)
            .ok_or_else(|| EvalError::MissingGt {
                episode_id: id.clone(),
            })?
            .locations;
        let goal = distances.goal_distance(ep)?;
        let record = match trajectories.get(id) {
            Some(traj) => {
                let r = score_trajectory(ep, traj, goal.as_ref(), reference, config.measures)?;
                let off = euclidean(&r.start_position, &ep.start_position);
                if off > START_TOLERANCE_M {
                    start_mismatch.push(StartMismatch {
                        episode_id: id.clone(),
                        distance: off,
                    });
                }
                r
            }
            None => score_at_reset(ep, goal.as_ref(), reference, config.measures),
        };
        records.push(record);
    }

    let metrics: Vec<_> = records.iter().filter_map(|r| r.metrics).collect();
    let with_trajectory: Vec<_> = records
        .iter()
        .filter(|r| trajectories.contains_key(&r.episode_id))
        .filter_map(|r| r.metrics)
        .collect();
    Ok(ScoreReport {
        aggregation: config.aggregation,
        dtw: config.measures.dtw,
        distance: config.distance,
        success_distance: config.measures.success_distance,
        missing_policy: config.missing,
        episodes: records.len(),
        with_trajectory: with_trajectory.len(),
        missing,
        start_mismatch,
        aggregate: aggregate(&metrics, config.aggregation),
        aggregate_with_trajectory: aggregate(&with_trajectory, config.aggregation),
        records,
    })
}

/// Check and replay one trajectory.
fn score_trajectory(
    ep: &Episode,
    traj: &[TrajectoryEntry],
    goal: &dyn GoalDistance,
    reference: &[[f64; 3]],
    config: MeasureConfig,
) -> Result<EpisodeRecord> {
    let id = &ep.episode_id.0;
    let bad = |index: usize, problem: String| EvalError::BadTrajectory {
        episode_id: id.clone(),
        index,
        problem,
    };
    let first = traj.first().ok_or_else(|| {
        bad(
            0,
            "the trajectory is empty; it must start with the reset state".into(),
        )
    })?;
    for (i, e) in traj.iter().enumerate() {
        let p = e.pos();
        if !p.iter().all(|v| v.is_finite()) {
            return Err(bad(i, format!("non-finite position {p:?}")));
        }
        if !e.heading.0.is_finite() {
            return Err(bad(i, format!("non-finite heading {}", e.heading.0)));
        }
        if e.stop && i == 0 {
            return Err(bad(
                0,
                "STOP at the reset state; entry 0 must be the state after reset".into(),
            ));
        }
        if e.stop && i + 1 < traj.len() {
            return Err(bad(
                i,
                format!(
                    "STOP here but the trajectory goes on to {} entries; the episode ends at STOP",
                    traj.len()
                ),
            ));
        }
    }
    let mut measures = EpisodeMeasures::reset(goal, reference, config, first.pos());
    let mut steps = Vec::with_capacity(traj.len() - 1);
    for e in &traj[1..] {
        measures.step(e.pos(), e.stop);
        steps.push(StepRecord {
            position: e.pos(),
            heading: e.heading.0,
            stop: e.stop,
            distance_to_goal: Some(measures.distance_to_goal()),
            ..Default::default()
        });
    }
    Ok(EpisodeRecord {
        episode_id: id.clone(),
        scene_id: ep.scene_id.clone(),
        start_position: first.pos(),
        start_heading: first.heading.0,
        steps,
        metrics: Some(measures.metrics()),
        ..Default::default()
    })
}

/// An episode without a trajectory: the agent never left the reset position.
fn score_at_reset(
    ep: &Episode,
    goal: &dyn GoalDistance,
    reference: &[[f64; 3]],
    config: MeasureConfig,
) -> EpisodeRecord {
    let measures = EpisodeMeasures::reset(goal, reference, config, ep.start_position);
    EpisodeRecord {
        episode_id: ep.episode_id.0.clone(),
        scene_id: ep.scene_id.clone(),
        start_position: ep.start_position,
        start_heading: heading_from_quaternion(ep.start_rotation),
        steps: Vec::new(),
        metrics: Some(measures.metrics()),
        ..Default::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn python_non_finite_tokens_are_quoted_outside_strings() {
        let s =
            r#"{"NaN": [{"position": [NaN, -Infinity, 1.0], "heading": Infinity, "stop": false}]}"#;
        let q = quote_python_non_finite(s);
        assert_eq!(
            q,
            r#"{"NaN": [{"position": ["NaN", "-Infinity", 1.0], "heading": "Infinity", "stop": false}]}"#
        );
        let t: Trajectories = serde_json::from_str(&q).unwrap();
        let e = &t["NaN"][0];
        assert!(e.position[0].0.is_nan());
        assert_eq!(e.position[1].0, f64::NEG_INFINITY);
        assert_eq!(e.heading.0, f64::INFINITY);
    }
}
