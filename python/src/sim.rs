//! `Simulator`: one episodes file (R2R-CE / RxR-CE schema) on the embedded simulator, one
//! episode at a time, for the Gymnasium env. Frames are handed to numpy without a copy
//! (the Vec the renderer filled becomes the array's buffer). At the end of an episode the
//! VLN-CE metrics come from `adanav_eval::EpisodeMeasures` over the positions taken, with
//! the gt file's reference path and the task's geodesic goal fields.

use std::path::PathBuf;

use adanav::{EnvSource, NavEnv};
use adanav_eval::{EpisodeMeasures, EpisodeMetrics, GoalDistance, MeasureConfig};
use adanav_model::sim_env::{SimEnv, SimEnvConfig, SimEnvSource};
use adanav_sim::render::Camera;
use adanav_sim::{Action, GtFile};
use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::err;

/// An RGB frame as a (height, width, 3) uint8 array that owns `rgb` (no copy).
pub(crate) fn frame_array(
    py: Python<'_>,
    rgb: Vec<u8>,
    width: u32,
    height: u32,
) -> PyResult<Py<PyAny>> {
    let flat = PyArray1::from_vec(py, rgb);
    Ok(flat
        .reshape([height as usize, width as usize, 3])?
        .into_any()
        .unbind())
}

/// The simulator config of a resolution and step cap (VLN-CE R2R defaults otherwise).
pub(crate) fn sim_config(
    width: u32,
    height: u32,
    hfov_deg: Option<f64>,
    max_steps: Option<usize>,
) -> PyResult<SimEnvConfig> {
    let mut cfg = SimEnvConfig::default();
    cfg.camera = Camera {
        width,
        height,
        hfov_deg: hfov_deg.unwrap_or(cfg.camera.hfov_deg),
        ..cfg.camera
    };
    cfg.camera.validate().map_err(err)?;
    if let Some(n) = max_steps {
        if n == 0 {
            return Err(err("max_steps: must be at least 1"));
        }
        cfg.agent.max_steps = n;
    }
    Ok(cfg)
}

struct Goal<'a>(&'a adanav_sim::task::NavTask);

impl GoalDistance for Goal<'_> {
    fn distance(&self, pos: [f64; 3]) -> f64 {
        self.0.distance_from(pos)
    }
}

/// The embedded simulator over an episodes file.
#[pyclass(module = "adanav._native")]
pub struct Simulator {
    source: SimEnvSource,
    episodes_path: PathBuf,
    gt: Option<GtFile>,
    env: Option<SimEnv>,
    /// Positions since reset (entry 0 the reset position).
    positions: Vec<[f64; 3]>,
    cfg: SimEnvConfig,
}

impl Simulator {
    fn env(&self) -> PyResult<&SimEnv> {
        self.env
            .as_ref()
            .ok_or_else(|| err("no episode running: call reset first"))
    }
}

#[pymethods]
impl Simulator {
    /// Episodes of `episodes` (`.json` / `.json.gz`); `gt` is the gt file with the reference
    /// paths the end-of-episode metrics need (`None`: no nDTW / SDTW, NE / SR / OS / SPL
    /// still given).
    #[new]
    #[pyo3(signature = (episodes, width=224, height=224, hfov_deg=None, max_steps=None, gt=None))]
    fn new(
        episodes: PathBuf,
        width: u32,
        height: u32,
        hfov_deg: Option<f64>,
        max_steps: Option<usize>,
        gt: Option<PathBuf>,
    ) -> PyResult<Self> {
        let cfg = sim_config(width, height, hfov_deg, max_steps)?;
        let source = SimEnvSource::from_file(&episodes, cfg).map_err(err)?;
        let gt = match gt {
            Some(p) => {
                Some(adanav_sim::read_gt(&p).map_err(|e| err(format!("{}: {e}", p.display())))?)
            }
            None => None,
        };
        Ok(Simulator {
            source,
            episodes_path: episodes,
            gt,
            env: None,
            positions: Vec::new(),
            cfg,
        })
    }

    /// Number of episodes.
    fn __len__(&self) -> usize {
        self.source.len()
    }

    /// Episode ids in file order.
    fn episode_ids(&self) -> Vec<String> {
        self.source
            .episodes()
            .iter()
            .map(|e| e.episode_id.0.clone())
            .collect()
    }

    /// Instructions in file order.
    fn instructions(&self) -> Vec<String> {
        self.source
            .episodes()
            .iter()
            .map(|e| e.instruction.instruction_text.clone())
            .collect()
    }

    /// The step cap (env steps, STOP included).
    #[getter]
    fn max_steps(&self) -> usize {
        self.cfg.agent.max_steps
    }

    /// Starts episode `index`; returns (frame, instruction, episode id).
    fn reset(&mut self, py: Python<'_>, index: usize) -> PyResult<(Py<PyAny>, String, String)> {
        let mut env = self.source.make(index).map_err(err)?;
        let frame = py.allow_threads(|| env.reset()).map_err(err)?;
        self.positions.clear();
        self.positions.push(env.pose().position);
        let out = (
            frame_array(py, frame.rgb, frame.width, frame.height)?,
            env.instruction().to_string(),
            env.episode_id().to_string(),
        );
        self.env = Some(env);
        Ok(out)
    }

    /// One primitive action (0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT); returns
    /// (frame, stop called, step cap reached).
    fn step(&mut self, py: Python<'_>, action: i64) -> PyResult<(Py<PyAny>, bool, bool)> {
        let a = u8::try_from(action)
            .ok()
            .and_then(Action::from_id)
            .ok_or_else(|| err(format!("action {action}: must be 0 (STOP), 1 (MOVE_FORWARD), 2 (TURN_LEFT) or 3 (TURN_RIGHT)")))?;
        let max_steps = self.cfg.agent.max_steps;
        let env = self
            .env
            .as_mut()
            .ok_or_else(|| err("no episode running: call reset first"))?;
        if env.stop_called() || env.steps_taken() as usize >= max_steps {
            return Err(err(format!(
                "episode {} is over: call reset",
                env.episode_id()
            )));
        }
        let (frame, _done) = py.allow_threads(|| env.step(a)).map_err(err)?;
        self.positions.push(env.pose().position);
        let stopped = env.stop_called();
        let capped = !stopped && env.steps_taken() as usize >= max_steps;
        Ok((
            frame_array(py, frame.rgb, frame.width, frame.height)?,
            stopped,
            capped,
        ))
    }

    /// The agent's pose: (position [x, y, z], heading radians).
    fn pose(&self) -> PyResult<([f64; 3], f64)> {
        let p = self.env()?.pose();
        Ok((p.position, p.heading))
    }

    /// Geodesic distance to the nearest goal, metres (inf when unreachable).
    fn distance_to_goal(&self) -> PyResult<f64> {
        Ok(self.env()?.distance_to_goal())
    }

    /// Env steps since reset, STOP included.
    fn steps_taken(&self) -> PyResult<u32> {
        Ok(self.env()?.steps_taken())
    }

    /// The running episode's VLN-CE metrics over the positions so far (NE, SR, OS, SPL,
    /// TL, steps, oracle NE, and with a gt file nDTW and SDTW), as `adanav score` computes
    /// them.
    fn metrics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let v = episode_metrics(self.env()?, &self.positions, self.gt.as_ref())?;
        let d = crate::metrics::metrics_dict(py, &v)?;
        if self.gt.is_none() {
            d.del_item("ndtw")?;
            d.del_item("sdtw")?;
        }
        Ok(d)
    }

    fn __repr__(&self) -> String {
        format!(
            "Simulator({}, {} episodes)",
            self.episodes_path.display(),
            self.source.len()
        )
    }
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(generate_dataset, m)?)?;
    m.add_class::<BatchSimulator>()?;
    m.add_class::<Simulator>()
}

/// `adanav generate`: an R2R-CE + RxR-CE dataset under `out` (small sizes for tests and
/// examples); returns the number of episodes per split as a dict.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(signature = (out, train=3000, val_seen=1000, val_unseen=1000, train_houses=None, val_unseen_houses=None, seed=0))]
fn generate_dataset(
    py: Python<'_>,
    out: PathBuf,
    train: usize,
    val_seen: usize,
    val_unseen: usize,
    train_houses: Option<usize>,
    val_unseen_houses: Option<usize>,
    seed: u64,
) -> PyResult<String> {
    use adanav_sim::dataset::DatasetConfig;
    let d = DatasetConfig::default();
    let cfg = DatasetConfig {
        seed,
        train_episodes: train,
        val_seen_episodes: val_seen,
        val_unseen_episodes: val_unseen,
        train_houses: train_houses.unwrap_or(if train + val_seen > 0 {
            d.train_houses
        } else {
            0
        }),
        val_unseen_houses: val_unseen_houses.unwrap_or(d.val_unseen_houses),
        ..d
    };
    let summary = py
        .allow_threads(|| adanav_sim::dataset::generate_dataset(&cfg, &out, &|_| {}))
        .map_err(|e| err(format!("{}: {e}", out.display())))?;
    serde_json::to_string(&summary).map_err(err)
}

/// N simulator episodes stepped together (the native vector env): one call steps every
/// slot on a thread pool of its own and returns one (N, H, W, 3) frame array.
#[pyclass(module = "adanav._native")]
pub struct BatchSimulator {
    source: SimEnvSource,
    gt: Option<GtFile>,
    envs: Vec<Option<SimEnv>>,
    positions: Vec<Vec<[f64; 3]>>,
    cfg: SimEnvConfig,
    pool: rayon::ThreadPool,
}

/// (frames (N, H, W, 3), stopped, capped, episode ids) of a batch step.
type BatchStep = (Py<PyAny>, Vec<bool>, Vec<bool>, Vec<String>);

/// What one slot did in a batch step.
struct SlotStep {
    frame: Vec<u8>,
    stopped: bool,
    capped: bool,
}

impl BatchSimulator {
    fn metrics_of(&self, slot: usize) -> PyResult<EpisodeMetrics> {
        let env = self.envs[slot]
            .as_ref()
            .ok_or_else(|| err(format!("slot {slot}: no episode")))?;
        episode_metrics(env, &self.positions[slot], self.gt.as_ref())
    }
}

/// The VLN-CE metrics of `env`'s episode over `positions` (entry 0 the reset position).
fn episode_metrics(
    env: &SimEnv,
    positions: &[[f64; 3]],
    gt: Option<&GtFile>,
) -> PyResult<EpisodeMetrics> {
    let id = env.episode_id();
    let reference: Vec<[f64; 3]> = match gt {
        Some(gt) => gt
            .get(id)
            .ok_or_else(|| err(format!("episode {id}: not in the gt file")))?
            .locations
            .clone(),
        None => Vec::new(),
    };
    let goal = Goal(env.task());
    let mut m = EpisodeMeasures::reset(&goal, &reference, MeasureConfig::default(), positions[0]);
    let n = positions.len();
    for (i, p) in positions.iter().enumerate().skip(1) {
        m.step(*p, env.stop_called() && i + 1 == n);
    }
    Ok(m.metrics())
}

#[pymethods]
impl BatchSimulator {
    /// `num_envs` slots over the episodes of `episodes`; `threads` for the pool (default:
    /// the machine's cores).
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (episodes, num_envs, width=224, height=224, hfov_deg=None, max_steps=None, gt=None, threads=None))]
    fn new(
        episodes: PathBuf,
        num_envs: usize,
        width: u32,
        height: u32,
        hfov_deg: Option<f64>,
        max_steps: Option<usize>,
        gt: Option<PathBuf>,
        threads: Option<usize>,
    ) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(err("num_envs: must be at least 1"));
        }
        let cfg = sim_config(width, height, hfov_deg, max_steps)?;
        let source = SimEnvSource::from_file(&episodes, cfg).map_err(err)?;
        let gt = match gt {
            Some(p) => {
                Some(adanav_sim::read_gt(&p).map_err(|e| err(format!("{}: {e}", p.display())))?)
            }
            None => None,
        };
        let n = threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
            .clamp(1, num_envs);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .map_err(err)?;
        Ok(BatchSimulator {
            source,
            gt,
            envs: (0..num_envs).map(|_| None).collect(),
            positions: vec![Vec::new(); num_envs],
            cfg,
            pool,
        })
    }

    /// One step of every slot: `resets[i]` >= 0 starts episode `resets[i]` in slot i
    /// (its action is ignored), else slot i executes `actions[i]`. Returns (frames (N, H,
    /// W, 3) uint8, stopped, capped, episode ids); a slot whose episode is over must be
    /// reset before it steps again.
    fn step(&mut self, py: Python<'_>, actions: Vec<i64>, resets: Vec<i64>) -> PyResult<BatchStep> {
        let n = self.envs.len();
        if actions.len() != n || resets.len() != n {
            return Err(err(format!(
                "actions / resets: {} / {} values for {n} envs",
                actions.len(),
                resets.len()
            )));
        }
        // Envs are made here, serially (they share the source's caches); steps and renders
        // run in parallel.
        for (i, &r) in resets.iter().enumerate() {
            if r >= 0 {
                self.envs[i] = Some(self.source.make(r as usize).map_err(err)?);
            } else {
                let a = actions[i];
                if u8::try_from(a).ok().and_then(Action::from_id).is_none() {
                    return Err(err(format!("actions[{i}] = {a}: must be 0, 1, 2 or 3")));
                }
                match &self.envs[i] {
                    None => return Err(err(format!("env {i}: reset it first"))),
                    Some(e)
                        if e.stop_called()
                            || e.steps_taken() as usize >= self.cfg.agent.max_steps =>
                    {
                        return Err(err(format!("env {i}: its episode is over, reset it")))
                    }
                    Some(_) => {}
                }
            }
        }
        let max_steps = self.cfg.agent.max_steps;
        let envs = &mut self.envs;
        let out: Vec<adanav::Result<SlotStep>> = py.allow_threads(|| {
            use rayon::prelude::*;
            self.pool.install(|| {
                envs.par_iter_mut()
                    .zip(actions.par_iter().zip(resets.par_iter()))
                    .map(|(env, (&a, &r))| {
                        let env = env.as_mut().ok_or_else(|| {
                            adanav::CoreError::invariant("env: a slot without an episode")
                        })?;
                        let frame = if r >= 0 {
                            env.reset()?
                        } else {
                            let action = Action::from_id(a as u8).unwrap_or(Action::Stop);
                            env.step(action)?.0
                        };
                        let stopped = env.stop_called();
                        Ok(SlotStep {
                            frame: frame.rgb,
                            stopped,
                            capped: !stopped && env.steps_taken() as usize >= max_steps,
                        })
                    })
                    .collect()
            })
        });
        let (w, h) = (
            self.cfg.camera.width as usize,
            self.cfg.camera.height as usize,
        );
        let mut frames = Vec::with_capacity(n * w * h * 3);
        let (mut stopped, mut capped, mut ids) = (Vec::new(), Vec::new(), Vec::new());
        for (i, s) in out.into_iter().enumerate() {
            let s = s.map_err(err)?;
            frames.extend_from_slice(&s.frame);
            stopped.push(s.stopped);
            capped.push(s.capped);
            let env = self.envs[i]
                .as_ref()
                .ok_or_else(|| err("slot without an episode"))?;
            if resets[i] >= 0 {
                self.positions[i].clear();
            }
            self.positions[i].push(env.pose().position);
            ids.push(env.episode_id().to_string());
        }
        let arr = PyArray1::from_vec(py, frames)
            .reshape([n, h, w, 3])?
            .into_any()
            .unbind();
        Ok((arr, stopped, capped, ids))
    }

    /// Per slot: (position, heading, geodesic distance to the goal).
    fn states(&self) -> PyResult<Vec<([f64; 3], f64, f64)>> {
        self.envs
            .iter()
            .enumerate()
            .map(|(i, e)| {
                let e = e
                    .as_ref()
                    .ok_or_else(|| err(format!("env {i}: reset it first")))?;
                let p = e.pose();
                Ok((p.position, p.heading, e.distance_to_goal()))
            })
            .collect()
    }

    /// The metrics of slot `slot`'s episode so far (at its end: the episode's).
    fn metrics<'py>(&self, py: Python<'py>, slot: usize) -> PyResult<Bound<'py, PyDict>> {
        if slot >= self.envs.len() {
            return Err(err(format!("slot {slot}: there are {}", self.envs.len())));
        }
        let d = crate::metrics::metrics_dict(py, &self.metrics_of(slot)?)?;
        if self.gt.is_none() {
            d.del_item("ndtw")?;
            d.del_item("sdtw")?;
        }
        Ok(d)
    }

    /// Episode ids in file order.
    fn episode_ids(&self) -> Vec<String> {
        self.source
            .episodes()
            .iter()
            .map(|e| e.episode_id.0.clone())
            .collect()
    }
}
