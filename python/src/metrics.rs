//! The VLN-CE metrics and scoring of `adanav score`, from Python: trajectory files, in-memory
//! trajectories (the r2r inference format as a dict), records.jsonl files, and single
//! episodes over arrays (straight-line goal distance, for data outside our scenes).

use std::path::{Path, PathBuf};

use adanav_eval::{
    Aggregation, DistanceKind, DtwVariant, EpisodeMeasures, EpisodeMetrics, EuclideanGoal,
    MeasureConfig, MissingPolicy, ScoreConfig, ScoreReport, Trajectories,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::err;

/// A snake_case enum value from its name (`-` accepted for `_`, as the CLI spells them).
fn named<T: serde::de::DeserializeOwned>(what: &str, name: &str, allowed: &str) -> PyResult<T> {
    serde_json::from_value(serde_json::Value::String(name.replace('-', "_")))
        .map_err(|_| err(format!("{what} {name:?}: use one of {allowed}")))
}

/// The settings of `adanav score` from its option values.
pub(crate) fn score_config(
    distance: &str,
    dtw: &str,
    aggregate: &str,
    threshold: f64,
    missing: &str,
) -> PyResult<ScoreConfig> {
    let cfg = ScoreConfig {
        measures: MeasureConfig {
            success_distance: threshold,
            dtw: named::<DtwVariant>("dtw", dtw, "fast, fast_compiled, exact")?,
        },
        distance: named::<DistanceKind>("distance", distance, "geodesic, euclidean")?,
        aggregation: named::<Aggregation>("aggregate", aggregate, "vlnce, navid, navila")?,
        missing: named::<MissingPolicy>("missing", missing, "reset, error")?,
    };
    cfg.measures.validate().map_err(err)?;
    Ok(cfg)
}

/// One episode's metrics as a dict (NE as `distance_to_goal`, SR `success`, OS
/// `oracle_success`, SPL `spl`, TL `path_length`, `steps_taken`, oracle NE
/// `oracle_distance_to_goal`, `ndtw`, `sdtw`).
pub(crate) fn metrics_dict<'py>(
    py: Python<'py>,
    m: &EpisodeMetrics,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("distance_to_goal", m.distance_to_goal)?;
    d.set_item("success", m.success)?;
    d.set_item("oracle_success", m.oracle_success)?;
    d.set_item("spl", m.spl)?;
    d.set_item("path_length", m.path_length)?;
    d.set_item("steps_taken", m.steps_taken)?;
    d.set_item("oracle_distance_to_goal", m.oracle_distance_to_goal)?;
    d.set_item("ndtw", m.ndtw)?;
    d.set_item("sdtw", m.sdtw)?;
    Ok(d)
}

fn finish(report: ScoreReport, out: Option<PathBuf>) -> PyResult<String> {
    if let Some(dir) = out {
        report
            .write(&dir)
            .map_err(|e| err(format!("{}: {e}", dir.display())))?;
    }
    report.metrics_json().map_err(err)
}

fn read_inputs(
    episodes: &Path,
    gt: &Path,
) -> PyResult<(adanav_sim::EpisodeFile, adanav_sim::GtFile)> {
    let e = adanav_sim::read_episodes(episodes)
        .map_err(|e| err(format!("{}: {e}", episodes.display())))?;
    let g = adanav_sim::read_gt(gt).map_err(|e| err(format!("{}: {e}", gt.display())))?;
    Ok((e, g))
}

/// `adanav score` over a trajectories file; returns metrics.json's text (and writes
/// metrics.json + records.jsonl into `out` when given).
#[pyfunction]
#[pyo3(signature = (episodes, gt, trajectories, distance="geodesic", dtw="fast", aggregate="vlnce", threshold=3.0, missing="reset", out=None))]
#[allow(clippy::too_many_arguments)]
fn score_files(
    py: Python<'_>,
    episodes: PathBuf,
    gt: PathBuf,
    trajectories: PathBuf,
    distance: &str,
    dtw: &str,
    aggregate: &str,
    threshold: f64,
    missing: &str,
    out: Option<PathBuf>,
) -> PyResult<String> {
    let cfg = score_config(distance, dtw, aggregate, threshold, missing)?;
    let report = py
        .allow_threads(|| adanav_eval::score_files(&episodes, &gt, &trajectories, &cfg))
        .map_err(|e| err(format!("scoring {}: {e}", trajectories.display())))?;
    finish(report, out)
}

/// The same over trajectories given as JSON text in the r2r inference format
/// (`{episode_id: [{"position": [x, y, z], "heading": h, "stop": b}, ...]}`).
#[pyfunction]
#[pyo3(signature = (episodes, gt, trajectories_json, distance="geodesic", dtw="fast", aggregate="vlnce", threshold=3.0, missing="reset", out=None))]
#[allow(clippy::too_many_arguments)]
fn score_trajectories(
    py: Python<'_>,
    episodes: PathBuf,
    gt: PathBuf,
    trajectories_json: &str,
    distance: &str,
    dtw: &str,
    aggregate: &str,
    threshold: f64,
    missing: &str,
    out: Option<PathBuf>,
) -> PyResult<String> {
    let cfg = score_config(distance, dtw, aggregate, threshold, missing)?;
    let traj: Trajectories =
        serde_json::from_str(trajectories_json).map_err(|e| err(format!("trajectories: {e}")))?;
    let (e, g) = read_inputs(&episodes, &gt)?;
    let report = py
        .allow_threads(|| adanav_eval::score(&e, &g, &traj, &cfg))
        .map_err(err)?;
    finish(report, out)
}

/// Scores a records.jsonl (of `adanav eval`, a plugin or a Ray run) as `adanav eval`
/// scores its own; returns metrics.json's text (written into `out` when given).
#[pyfunction]
#[pyo3(signature = (episodes, gt, records, out=None))]
fn score_records(
    py: Python<'_>,
    episodes: PathBuf,
    gt: PathBuf,
    records: PathBuf,
    out: Option<PathBuf>,
) -> PyResult<String> {
    let recs = adanav_run::read_records(&records).map_err(err)?;
    let (mut e, g) = read_inputs(&episodes, &gt)?;
    let have: std::collections::HashSet<&str> =
        recs.iter().map(|r| r.episode_id.as_str()).collect();
    // Like `adanav eval`: the episodes with a record (a --limit run scores its selection).
    e.episodes
        .retain(|ep| have.contains(ep.episode_id.0.as_str()));
    let traj = adanav_run::record_trajectories(&recs);
    let report = py
        .allow_threads(|| adanav_eval::score(&e, &g, &traj, &ScoreConfig::default()))
        .map_err(|x| err(format!("scoring {}: {x}", records.display())))?;
    let json = report.metrics_json().map_err(err)?;
    if let Some(dir) = out {
        let path = dir.join("metrics.json");
        adanav_sim::write_atomic(&path, json.as_bytes())
            .map_err(|x| err(format!("{}: {x}", path.display())))?;
    }
    Ok(json)
}

/// One episode's metrics over arrays: `positions` (entry 0 the reset position, then one
/// per env step), whether the last step was STOP, the reference path (nDTW) and the goal
/// positions (straight-line distance to the nearest).
#[pyfunction]
#[pyo3(signature = (positions, stop, reference, goals, threshold=3.0, dtw="fast"))]
fn episode_metrics<'py>(
    py: Python<'py>,
    positions: Vec<[f64; 3]>,
    stop: bool,
    reference: Vec<[f64; 3]>,
    goals: Vec<[f64; 3]>,
    threshold: f64,
    dtw: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let cfg = MeasureConfig {
        success_distance: threshold,
        dtw: named::<DtwVariant>("dtw", dtw, "fast, fast_compiled, exact")?,
    };
    cfg.validate().map_err(err)?;
    if positions.is_empty() {
        return Err(err("positions: empty; entry 0 must be the reset position"));
    }
    if goals.is_empty() {
        return Err(err("goals: empty; give at least one goal position"));
    }
    if let Some(i) = positions
        .iter()
        .position(|p| !p.iter().all(|v| v.is_finite()))
    {
        return Err(err(format!("positions[{i}]: not finite")));
    }
    if stop && positions.len() < 2 {
        return Err(err("stop: STOP needs a step after the reset position"));
    }
    let goal = EuclideanGoal::new(goals);
    let mut m = EpisodeMeasures::reset(&goal, &reference, cfg, positions[0]);
    let n = positions.len();
    for (i, p) in positions.iter().enumerate().skip(1) {
        m.step(*p, stop && i + 1 == n);
    }
    metrics_dict(py, &m.metrics())
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(score_files, m)?)?;
    m.add_function(wrap_pyfunction!(score_trajectories, m)?)?;
    m.add_function(wrap_pyfunction!(score_records, m)?)?;
    m.add_function(wrap_pyfunction!(episode_metrics, m)?)?;
    Ok(())
}
