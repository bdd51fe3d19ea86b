//! Heuristic-to-RL training with the group rollouts done elsewhere (Ray actors): the
//! driver runs `adanav::train_with`, whose rollout step hands the iteration's UAR weights
//! (safetensors bytes), lambda and (episode, rollout index) jobs to a Python callback; each
//! worker rebuilds the iteration's `training_agent` with `train_rollouts` and returns its
//! rollouts as JSON. The update stays on the driver, so the trained block equals the
//! single-process one for the same seed.

use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::sync::atomic::{AtomicU64, Ordering};

use adanav::{
    training_agent, EntropyHistory, EnvSource, FeatureDims, ModeSet, NavEnv, NavModel, Rollout,
    TrainConfig, TrainOptions, UarBlock, UarDims,
};
use adanav_model::sim_env::SimEnvSource;
use pyo3::prelude::*;
use pyo3::types::PyBytes;

use crate::err;
use crate::plugin::{PyModel, PySimSource, PyUserSource, Stash};
use crate::sim::sim_config;

fn train_config(config_json: &str) -> PyResult<TrainConfig> {
    let cfg: TrainConfig =
        serde_json::from_str(config_json).map_err(|e| err(format!("train config: {e}")))?;
    cfg.validate().map_err(err)?;
    Ok(cfg)
}

/// A file of its own in the temp directory (workers of one machine share it).
fn temp_file(what: &str) -> PathBuf {
    static N: AtomicU64 = AtomicU64::new(0);
    std::env::temp_dir().join(format!(
        "adanav-{what}-{}-{}.safetensors",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ))
}

fn uar_bytes(uar: &UarBlock) -> adanav::Result<Vec<u8>> {
    let path = temp_file("uar-out");
    uar.save(&path)?;
    let bytes = std::fs::read(&path).map_err(|e| adanav::CoreError::io(&path, e));
    let _ = std::fs::remove_file(&path);
    bytes
}

fn uar_from_bytes(bytes: &[u8], dims: UarDims) -> PyResult<UarBlock> {
    let path = temp_file("uar-in");
    std::fs::write(&path, bytes).map_err(|e| err(format!("{}: {e}", path.display())))?;
    let uar = UarBlock::load(&path, dims);
    let _ = std::fs::remove_file(&path);
    uar.map_err(err)
}

/// The training driver: [`adanav::train_with`] with `rollout_fn(uar_bytes, lambda, jobs)`
/// (jobs as (episode index, rollout index) pairs; returns one rollout JSON text per job, in
/// job order). Returns `{"iterations_done", "logs"}` as JSON text.
#[pyfunction]
#[pyo3(signature = (feature_dims, num_episodes, out, config_json, rollout_fn, resume=false, max_iterations_this_call=None))]
#[allow(clippy::too_many_arguments)]
fn train_distributed(
    py: Python<'_>,
    feature_dims: (usize, usize),
    num_episodes: usize,
    out: PathBuf,
    config_json: &str,
    rollout_fn: Py<PyAny>,
    resume: bool,
    max_iterations_this_call: Option<usize>,
) -> PyResult<String> {
    let cfg = train_config(config_json)?;
    let stash: Stash = Rc::default();
    let dims = FeatureDims {
        obs: feature_dims.0,
        instr: feature_dims.1,
    };
    let opts = TrainOptions {
        run_dir: Some(&out),
        resume,
        max_iterations_this_call,
    };
    let outcome = adanav::train_with(dims, num_episodes, &cfg, opts, |agent, jobs| {
        let uar = agent.uar.as_ref().ok_or_else(|| {
            adanav::CoreError::invariant("a training agent without its UAR block")
        })?;
        let bytes = uar_bytes(uar)?;
        let texts: Vec<String> = rollout_fn
            .bind(py)
            .call1((
                PyBytes::new(py, &bytes),
                agent.trigger.lambda,
                jobs.to_vec(),
            ))
            .and_then(|o| o.extract())
            .map_err(|e| adanav::CoreError::Model {
                call: "rollouts",
                episode_id: String::new(),
                problem: crate::plugin::keep(&stash, e),
                source: None,
            })?;
        texts
            .iter()
            .map(|t| {
                serde_json::from_str::<Rollout>(t).map_err(|e| {
                    adanav::CoreError::config("train.rollouts", format!("not a rollout: {e}"))
                })
            })
            .collect()
    })
    .map_err(|e| crate::plugin::raise(&stash, e))?;
    serde_json::to_string(&serde_json::json!({
        "iterations_done": outcome.iterations_done,
        "logs": outcome.logs,
    }))
    .map_err(err)
}

fn run_jobs<M, S>(
    model: &mut M,
    source: &S,
    cfg: &TrainConfig,
    uar_bytes: &[u8],
    lambda: f64,
    jobs: &[(usize, u64)],
) -> PyResult<Vec<Rollout>>
where
    M: NavModel,
    S: EnvSource,
    S::Env: NavEnv<Obs = M::Obs>,
{
    let modes = ModeSet::from_kind(&cfg.modes).map_err(err)?;
    let f = model.feature_dims();
    let dims = UarDims {
        history: EntropyHistory::feature_len(&cfg.agent.history, modes.num_outputs()),
        obs: f.obs,
        instr: f.instr,
        outputs: modes.num_outputs(),
    };
    let uar = uar_from_bytes(uar_bytes, dims)?;
    let agent = training_agent(cfg, &modes, &uar, lambda);
    let envs = jobs
        .iter()
        .map(|&(i, r)| Ok((source.make(i)?, r)))
        .collect::<adanav::Result<Vec<_>>>()
        .map_err(err)?;
    agent.run_batch(model, envs).map_err(err)
}

fn to_json(rollouts: &[Rollout]) -> PyResult<Vec<String>> {
    rollouts
        .iter()
        .map(|r| {
            serde_json::to_string(r).map_err(|e| {
                err(format!(
                    "episode {}: the rollout does not serialise ({e})",
                    r.record.episode_id
                ))
            })
        })
        .collect()
}

/// A worker's share of an iteration: rebuilds the iteration's training agent from
/// `uar_bytes` and `lambda` and runs `jobs` with the embedded model (`model` None) or a
/// model adapter, on the simulator or the envs of `env_factory`. Returns one rollout JSON
/// text per job.
#[pyfunction]
#[pyo3(signature = (episodes, config_json, uar_bytes, lambda_, jobs, model=None, checkpoint=None, env_factory=None, width=224, height=224, hfov_deg=None, max_steps=None))]
#[allow(clippy::too_many_arguments)]
fn train_rollouts(
    py: Python<'_>,
    episodes: PathBuf,
    config_json: &str,
    uar_bytes: &[u8],
    lambda_: f64,
    jobs: Vec<(usize, u64)>,
    model: Option<Py<PyAny>>,
    checkpoint: Option<PathBuf>,
    env_factory: Option<Py<PyAny>>,
    width: u32,
    height: u32,
    hfov_deg: Option<f64>,
    max_steps: Option<usize>,
) -> PyResult<Vec<String>> {
    let cfg = train_config(config_json)?;
    let file = adanav_sim::read_episodes(&episodes)
        .map_err(|e| err(format!("{}: {e}", episodes.display())))?;
    let Some(model) = model else {
        let mut m = crate::embedded::load(checkpoint)?;
        let source = SimEnvSource::new(file.episodes, m.sim_config()).map_err(err)?;
        let rollouts =
            py.allow_threads(|| run_jobs(&mut m, &source, &cfg, uar_bytes, lambda_, &jobs))?;
        return to_json(&rollouts);
    };
    let stash: Stash = Rc::default();
    let mut m = PyModel::new(py, model, stash.clone())?;
    let sim = sim_config(width, height, hfov_deg, max_steps)?;
    let rollouts = match env_factory {
        None => {
            let source = PySimSource(SimEnvSource::new(file.episodes, sim).map_err(err)?);
            run_jobs(&mut m, &source, &cfg, uar_bytes, lambda_, &jobs)
        }
        Some(factory) => {
            let source = PyUserSource {
                episodes: file.episodes,
                factory,
                max_steps: sim.agent.max_steps,
                stash: stash.clone(),
            };
            run_jobs(&mut m, &source, &cfg, uar_bytes, lambda_, &jobs)
        }
    }
    .map_err(|e| match stash.borrow_mut().take() {
        Some(p) => p,
        None => e,
    })?;
    to_json(&rollouts)
}

/// The feature sizes of the embedded model (what the driver's UAR block needs).
#[pyfunction]
#[pyo3(signature = (checkpoint=None))]
fn embedded_feature_dims(checkpoint: Option<PathBuf>) -> PyResult<(usize, usize)> {
    let m = crate::embedded::load(checkpoint)?;
    let d = m.feature_dims();
    Ok((d.obs, d.instr))
}

/// Number of episodes of an episodes file.
#[pyfunction]
fn count_episodes(episodes: PathBuf) -> PyResult<usize> {
    let p: &Path = &episodes;
    Ok(adanav_sim::read_episodes(p)
        .map_err(|e| err(format!("{}: {e}", p.display())))?
        .episodes
        .len())
}

/// (episode id, instruction) of every episode of an episodes file, in file order, read
/// without building scenes.
#[pyfunction]
fn episode_list(episodes: PathBuf) -> PyResult<Vec<(String, String)>> {
    let p: &Path = &episodes;
    Ok(adanav_sim::read_episodes(p)
        .map_err(|e| err(format!("{}: {e}", p.display())))?
        .episodes
        .into_iter()
        .map(|e| (e.episode_id.0, e.instruction.instruction_text))
        .collect())
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(episode_list, m)?)?;
    m.add_function(wrap_pyfunction!(train_distributed, m)?)?;
    m.add_function(wrap_pyfunction!(train_rollouts, m)?)?;
    m.add_function(wrap_pyfunction!(embedded_feature_dims, m)?)?;
    m.add_function(wrap_pyfunction!(count_episodes, m)?)?;
    Ok(())
}
