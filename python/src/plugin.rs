//! AdaNav as a plugin around a Python model, optionally on a Python env: `PyModel`
//! implements `adanav::NavModel` and `PyUserEnv` `adanav::NavEnv` over the canonical
//! adapters of `adanav/plugin.py` (which turn what users return into plain values), so the
//! same `run_eval_in` / `adanav::train` code as the CLI runs the loop and writes the records.
//!
//! The loop holds the GIL while it runs (every model and env call is Python). A Python
//! exception raised in a callback is kept and re-raised as itself when the Rust call
//! returns, so a user sees their own traceback rather than a string.

use std::cell::RefCell;
use std::path::PathBuf;
use std::rc::Rc;
use std::time::Instant;

use adanav::{
    action_entropy, ActOutput, ActRequest, CoreError, EntropyBound, EntropyHistory, EnvSource,
    EpisodeStart, FeatureDims, HistoryConfig, ModeSet, NavEnv, NavModel, PriorConfig, ReasonOutput,
    ReasonRequest, TokenDistributions, TrainConfig, TrainOptions, TriggerState, UarBlock, UarInput,
};
use adanav_model::features::{instr_features, obs_features};
use adanav_model::parse::{parse_action, ParserConfig};
use adanav_model::sim_env::{SimEnv, SimEnvConfig, SimEnvSource};
use adanav_run::oracle_reasoning::{
    OracleAt, OracleEnv, OracleEnvSource, OracleObs, OracleSlots, ReasoningText,
    REASONING_TEXT_FILE,
};
use adanav_run::{run_eval_in, AgentSpec, EvalOptions, EvalSummary};
use adanav_sim::{Action, Episode, Pose};
use numpy::{PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::err;
use crate::sim::{frame_array, sim_config};

/// The first Python exception raised by a callback of the running loop.
pub(crate) type Stash = Rc<RefCell<Option<PyErr>>>;

pub(crate) fn keep(stash: &Stash, e: PyErr) -> String {
    let msg = e.to_string();
    let mut s = stash.borrow_mut();
    if s.is_none() {
        *s = Some(e);
    }
    msg
}

/// The Rust error of a failed loop, or the Python exception that caused it.
pub(crate) fn raise(stash: &Stash, e: impl std::fmt::Display) -> PyErr {
    match stash.borrow_mut().take() {
        Some(py_err) => py_err,
        None => err(e),
    }
}

fn model_err(stash: &Stash, call: &'static str, episode_id: &str, e: PyErr) -> CoreError {
    CoreError::Model {
        call,
        episode_id: episode_id.to_string(),
        problem: keep(stash, e),
        source: None,
    }
}

fn env_err(stash: &Stash, episode_id: &str, e: PyErr) -> CoreError {
    CoreError::Env {
        episode_id: episode_id.to_string(),
        problem: keep(stash, e),
    }
}

/// What the model adapter's `act` returns (see `adanav/plugin.py`).
type ActTuple = (
    String,
    Option<Vec<u8>>,
    String,
    Vec<Vec<f32>>,
    usize,
    Option<Vec<f32>>,
    Option<Vec<f32>>,
    Option<u32>,
    Option<Py<PyAny>>,
);

fn distributions(
    kind: &str,
    d: Vec<Vec<f32>>,
    vocab_size: usize,
) -> Result<TokenDistributions, String> {
    match kind {
        "logprobs" => {
            if vocab_size == 0 {
                return Err("top-k logprobs need vocab_size (the model's vocabulary size)".into());
            }
            Ok(TokenDistributions::TopK {
                logprobs: d,
                vocab_size,
            })
        }
        "probs" => Ok(TokenDistributions::FullProbs(d)),
        "logits" => Ok(TokenDistributions::FullLogits(d)),
        other => Err(format!(
            "distribution kind {other:?}: use logprobs, probs or logits"
        )),
    }
}

/// A Python model behind `adanav::NavModel` (observations are Python objects).
pub struct PyModel {
    obj: Py<PyAny>,
    dims: FeatureDims,
    parser: ParserConfig,
    /// Per slot: episode id and the light encoder's instruction features.
    slots: Vec<(String, Vec<f32>)>,
    stash: Stash,
}

impl PyModel {
    pub(crate) fn new(py: Python<'_>, obj: Py<PyAny>, stash: Stash) -> PyResult<PyModel> {
        let (o, i): (usize, usize) = obj.bind(py).call_method0("feature_dims")?.extract()?;
        Ok(PyModel {
            obj,
            dims: FeatureDims { obs: o, instr: i },
            parser: ParserConfig::default(),
            slots: Vec::new(),
            stash,
        })
    }

    fn episode(&self, slot: usize) -> &str {
        self.slots.get(slot).map(|s| s.0.as_str()).unwrap_or("")
    }

    /// Puts a text written by someone else (the oracle) into the model's context where its
    /// own reasoning would go: the adapter's `insert_reasoning(slot, mode, text)`; returns
    /// the tokens it counts.
    fn insert_reasoning(
        &self,
        slot: usize,
        mode: adanav_eval::ReasoningMode,
        text: &str,
    ) -> adanav::Result<u32> {
        Python::with_gil(|py| {
            self.obj
                .bind(py)
                .call_method1("insert_reasoning", (slot, mode.name(), text))
                .and_then(|o| o.extract::<u32>())
                .map_err(|e| model_err(&self.stash, "insert_reasoning", self.episode(slot), e))
        })
    }

    fn act_one(
        &self,
        py: Python<'_>,
        slot: usize,
        obs: &Py<PyAny>,
    ) -> Result<ActOutput, CoreError> {
        let id = self.episode(slot);
        let t0 = Instant::now();
        let out = self
            .obj
            .bind(py)
            .call_method1("act", (slot, obs.bind(py)))
            .and_then(|o| o.extract::<ActTuple>())
            .map_err(|e| model_err(&self.stash, "act", id, e))?;
        let wall_ms = t0.elapsed().as_secs_f64() * 1e3;
        let (text, actions, kind, dists, vocab, obs_f, instr_f, tokens, rgb) = out;
        let bad = |problem: String| CoreError::Model {
            call: "act",
            episode_id: id.to_string(),
            problem,
            source: None,
        };
        let actions = match actions {
            Some(ids) => ids
                .iter()
                .map(|&a| {
                    Action::from_id(a)
                        .ok_or_else(|| bad(format!("action id {a}: must be 0 (STOP), 1, 2 or 3")))
                })
                .collect::<Result<Vec<_>, _>>()?,
            None => parse_action(&text, &self.parser).actions,
        };
        let n_tokens = dists.len() as u32;
        let distributions = distributions(&kind, dists, vocab).map_err(bad)?;
        let obs_features = match obs_f {
            Some(f) => f,
            None => {
                let rgb = rgb.ok_or_else(|| {
                    bad("no obs_features and no RGB frame (obs['rgb']) to compute them from".into())
                })?;
                let a: PyReadonlyArray3<'_, u8> = rgb.bind(py).extract().map_err(|e| {
                    bad(format!(
                        "obs['rgb'] must be a uint8 (height, width, 3) array: {e}"
                    ))
                })?;
                let shape = a.shape();
                if shape[2] != 3 {
                    return Err(bad(format!(
                        "obs['rgb'] has shape {shape:?}, want (h, w, 3)"
                    )));
                }
                let (h, w) = (shape[0] as u32, shape[1] as u32);
                match a.as_slice() {
                    Ok(s) => obs_features(s, w, h),
                    Err(_) => obs_features(&a.as_array().iter().copied().collect::<Vec<_>>(), w, h),
                }
            }
        };
        let instr_features = match instr_f {
            Some(f) => f,
            None => self
                .slots
                .get(slot)
                .map(|s| s.1.clone())
                .unwrap_or_default(),
        };
        for (what, got, want) in [
            ("obs_features", obs_features.len(), self.dims.obs),
            ("instr_features", instr_features.len(), self.dims.instr),
        ] {
            if got != want {
                return Err(bad(format!(
                    "{what} has {got} values, but feature_dims() says {want}"
                )));
            }
        }
        Ok(ActOutput {
            text,
            actions,
            distributions,
            obs_features,
            instr_features,
            tokens: tokens.unwrap_or(n_tokens),
            wall_ms,
        })
    }
}

impl NavModel for PyModel {
    type Obs = Py<PyAny>;

    fn feature_dims(&self) -> FeatureDims {
        self.dims
    }

    fn begin(&mut self, slot: usize, e: &EpisodeStart) -> adanav::Result<()> {
        if self.slots.len() <= slot {
            self.slots.resize(slot + 1, (String::new(), Vec::new()));
        }
        self.slots[slot] = (e.episode_id.clone(), instr_features(&e.instruction));
        Python::with_gil(|py| {
            self.obj
                .bind(py)
                .call_method1("begin", (slot, &e.episode_id, &e.instruction, e.seed))
                .map(|_| ())
                .map_err(|x| model_err(&self.stash, "begin", &e.episode_id, x))
        })
    }

    fn act(&mut self, requests: &[ActRequest<'_, Py<PyAny>>]) -> adanav::Result<Vec<ActOutput>> {
        Python::with_gil(|py| {
            requests
                .iter()
                .map(|r| self.act_one(py, r.slot, r.obs))
                .collect()
        })
    }

    fn reason(&mut self, requests: &[ReasonRequest]) -> adanav::Result<Vec<ReasonOutput>> {
        Python::with_gil(|py| {
            requests
                .iter()
                .map(|r| {
                    let t0 = Instant::now();
                    let (text, tokens): (String, u32) = self
                        .obj
                        .bind(py)
                        .call_method1("reason", (r.slot, r.mode.name()))
                        .and_then(|o| o.extract())
                        .map_err(|e| model_err(&self.stash, "reason", self.episode(r.slot), e))?;
                    Ok(ReasonOutput {
                        text,
                        tokens,
                        wall_ms: t0.elapsed().as_secs_f64() * 1e3,
                    })
                })
                .collect()
        })
    }

    fn observe(&mut self, slot: usize, obs: &Py<PyAny>) -> adanav::Result<()> {
        Python::with_gil(|py| {
            self.obj
                .bind(py)
                .call_method1("observe", (slot, obs.bind(py)))
                .map(|_| ())
                .map_err(|e| model_err(&self.stash, "observe", self.episode(slot), e))
        })
    }

    fn end(&mut self, slots: &[usize]) -> adanav::Result<()> {
        Python::with_gil(|py| {
            for &s in slots {
                self.obj
                    .bind(py)
                    .call_method1("end", (s,))
                    .map_err(|e| model_err(&self.stash, "end", self.episode(s), e))?;
            }
            Ok(())
        })
    }
}

/// The simulator with observations as Python dicts `{"rgb": (h, w, 3) uint8, "instruction"}`.
pub struct PySimEnv(SimEnv);

fn sim_obs(frame: adanav_model::RgbFrame, instruction: &str) -> adanav::Result<Py<PyAny>> {
    Python::with_gil(|py| {
        let d = PyDict::new(py);
        d.set_item(
            "rgb",
            frame_array(py, frame.rgb, frame.width, frame.height)?,
        )?;
        d.set_item("instruction", instruction)?;
        Ok(d.into_any().unbind())
    })
    .map_err(|e: PyErr| CoreError::Env {
        episode_id: String::new(),
        problem: e.to_string(),
    })
}

impl NavEnv for PySimEnv {
    type Obs = Py<PyAny>;

    fn episode_id(&self) -> &str {
        self.0.episode_id()
    }

    fn scene_id(&self) -> &str {
        self.0.scene_id()
    }

    fn instruction(&self) -> &str {
        self.0.instruction()
    }

    fn reset(&mut self) -> adanav::Result<Py<PyAny>> {
        let f = self.0.reset()?;
        sim_obs(f, self.0.instruction())
    }

    fn step(&mut self, action: Action) -> adanav::Result<(Py<PyAny>, bool)> {
        let (f, done) = self.0.step(action)?;
        Ok((sim_obs(f, self.0.instruction())?, done))
    }

    fn distance_to_goal(&self) -> f64 {
        self.0.distance_to_goal()
    }

    fn pose(&self) -> Pose {
        self.0.pose()
    }

    fn stop_called(&self) -> bool {
        self.0.stop_called()
    }

    fn steps_taken(&self) -> u32 {
        self.0.steps_taken()
    }
}

/// [`PySimEnv`]s over an episodes file.
pub struct PySimSource(pub(crate) SimEnvSource);

impl EnvSource for PySimSource {
    type Env = PySimEnv;

    fn len(&self) -> usize {
        self.0.len()
    }

    fn make(&self, index: usize) -> adanav::Result<PySimEnv> {
        Ok(PySimEnv(self.0.make(index)?))
    }
}

/// An observation of the plugin loop with the oracle's texts: the Python dict the user's
/// model reads (as [`PySimEnv`]'s), and where the oracle speaks from.
pub struct PyOracleObs {
    py: Py<PyAny>,
    at: OracleAt,
}

/// The simulator for the plugin loop with the oracle's texts (privileged ground truth).
pub struct PyOracleEnv(OracleEnv);

impl PyOracleEnv {
    fn obs(&self, o: OracleObs) -> adanav::Result<PyOracleObs> {
        Ok(PyOracleObs {
            py: sim_obs(o.rgb, self.0.instruction())?,
            at: o.oracle,
        })
    }
}

impl NavEnv for PyOracleEnv {
    type Obs = PyOracleObs;

    fn episode_id(&self) -> &str {
        self.0.episode_id()
    }

    fn scene_id(&self) -> &str {
        self.0.scene_id()
    }

    fn instruction(&self) -> &str {
        self.0.instruction()
    }

    fn reset(&mut self) -> adanav::Result<PyOracleObs> {
        let o = self.0.reset()?;
        self.obs(o)
    }

    fn step(&mut self, action: Action) -> adanav::Result<(PyOracleObs, bool)> {
        let (o, done) = self.0.step(action)?;
        Ok((self.obs(o)?, done))
    }

    fn distance_to_goal(&self) -> f64 {
        self.0.distance_to_goal()
    }

    fn pose(&self) -> Pose {
        self.0.pose()
    }

    fn stop_called(&self) -> bool {
        self.0.stop_called()
    }

    fn steps_taken(&self) -> u32 {
        self.0.steps_taken()
    }
}

/// [`PyOracleEnv`]s over an episodes file.
pub struct PyOracleSource(OracleEnvSource);

impl EnvSource for PyOracleSource {
    type Env = PyOracleEnv;

    fn len(&self) -> usize {
        self.0.len()
    }

    fn make(&self, index: usize) -> adanav::Result<PyOracleEnv> {
        Ok(PyOracleEnv(self.0.make(index)?))
    }
}

/// The user's model with the oracle's texts in place of its own (`reasoning_text="oracle"`
/// or `"oracle:Q"`): a reasoning call asks the model to take the oracle's text into its
/// context (`insert_reasoning`), or, with probability Q, to write its own (`reason`).
pub struct PyOracleModel {
    inner: PyModel,
    slots: OracleSlots,
}

impl PyOracleModel {
    fn inner_requests<'a>(
        &mut self,
        requests: &[ActRequest<'a, PyOracleObs>],
    ) -> Vec<ActRequest<'a, Py<PyAny>>> {
        for r in requests {
            self.slots.keep(r.slot, &r.obs.at);
        }
        requests
            .iter()
            .map(|r| ActRequest {
                slot: r.slot,
                obs: &r.obs.py,
            })
            .collect()
    }
}

impl NavModel for PyOracleModel {
    type Obs = PyOracleObs;

    fn feature_dims(&self) -> FeatureDims {
        self.inner.feature_dims()
    }

    fn begin(&mut self, slot: usize, e: &EpisodeStart) -> adanav::Result<()> {
        self.inner.begin(slot, e)?;
        self.slots.begin(slot, e.seed);
        Ok(())
    }

    fn act(&mut self, requests: &[ActRequest<'_, PyOracleObs>]) -> adanav::Result<Vec<ActOutput>> {
        let inner = self.inner_requests(requests);
        self.inner.act(&inner)
    }

    fn reason(&mut self, requests: &[ReasonRequest]) -> adanav::Result<Vec<ReasonOutput>> {
        requests
            .iter()
            .map(|r| {
                if self.slots.own(r.slot) {
                    let mut out = self.inner.reason(std::slice::from_ref(r))?;
                    return out.pop().ok_or_else(|| CoreError::Model {
                        call: "reason",
                        episode_id: String::new(),
                        problem: format!("the model returned no text for slot {}", r.slot),
                        source: None,
                    });
                }
                let t0 = Instant::now();
                let text = self.slots.text(r.slot, r.mode)?;
                let tokens = self.inner.insert_reasoning(r.slot, r.mode, &text)?;
                Ok(ReasonOutput {
                    text,
                    tokens,
                    wall_ms: t0.elapsed().as_secs_f64() * 1e3,
                })
            })
            .collect()
    }

    fn observe(&mut self, slot: usize, obs: &PyOracleObs) -> adanav::Result<()> {
        self.slots.keep(slot, &obs.at);
        self.inner.observe(slot, &obs.py)
    }

    fn end(&mut self, slots: &[usize]) -> adanav::Result<()> {
        self.inner.end(slots)
    }
}

/// The reasoning text of a plugin run, checked: the oracle's needs the simulator.
fn plugin_text(reasoning_text: &str, env_factory: &Option<Py<PyAny>>) -> PyResult<ReasoningText> {
    let text: ReasoningText = reasoning_text
        .parse()
        .map_err(|e| PyValueError::new_err(format!("reasoning_text: {e}")))?;
    if text.is_oracle() && env_factory.is_some() {
        return Err(PyValueError::new_err(format!(
            "reasoning_text={reasoning_text:?} reads the simulator's ground truth: leave \
             env_factory out (the oracle has no texts for a user's env)"
        )));
    }
    Ok(text)
}

/// A Python env (the adapter of `adanav/plugin.py`) for one episode.
pub struct PyUserEnv {
    obj: Py<PyAny>,
    episode_id: String,
    scene_id: String,
    instruction: String,
    max_steps: usize,
    distance: f64,
    pose: Pose,
    steps: u32,
    stopped: bool,
    stash: Stash,
}

/// (obs, done, distance to goal, position, heading) of the env adapter's `step`.
type StepTuple = (Py<PyAny>, bool, f64, [f64; 3], f64);

impl NavEnv for PyUserEnv {
    type Obs = Py<PyAny>;

    fn episode_id(&self) -> &str {
        &self.episode_id
    }

    fn scene_id(&self) -> &str {
        &self.scene_id
    }

    fn instruction(&self) -> &str {
        &self.instruction
    }

    fn reset(&mut self) -> adanav::Result<Py<PyAny>> {
        let (obs, d, p, h): (Py<PyAny>, f64, [f64; 3], f64) = Python::with_gil(|py| {
            self.obj
                .bind(py)
                .call_method0("reset")
                .and_then(|o| o.extract())
        })
        .map_err(|e| env_err(&self.stash, &self.episode_id, e))?;
        self.distance = d;
        self.pose = Pose {
            position: p,
            heading: h,
        };
        self.steps = 0;
        self.stopped = false;
        Ok(obs)
    }

    fn step(&mut self, action: Action) -> adanav::Result<(Py<PyAny>, bool)> {
        let (obs, done, d, p, h): StepTuple = Python::with_gil(|py| {
            self.obj
                .bind(py)
                .call_method1("step", (action.id(),))
                .and_then(|o| o.extract())
        })
        .map_err(|e| env_err(&self.stash, &self.episode_id, e))?;
        self.steps += 1;
        self.stopped |= action == Action::Stop;
        self.distance = d;
        self.pose = Pose {
            position: p,
            heading: h,
        };
        let over = done || self.stopped || self.steps as usize >= self.max_steps;
        Ok((obs, over))
    }

    fn distance_to_goal(&self) -> f64 {
        self.distance
    }

    fn pose(&self) -> Pose {
        self.pose
    }

    fn stop_called(&self) -> bool {
        self.stopped
    }

    fn steps_taken(&self) -> u32 {
        self.steps
    }
}

/// Python envs made by a factory, one per episode of the file.
pub struct PyUserSource {
    pub(crate) episodes: Vec<Episode>,
    pub(crate) factory: Py<PyAny>,
    pub(crate) max_steps: usize,
    pub(crate) stash: Stash,
}

impl EnvSource for PyUserSource {
    type Env = PyUserEnv;

    fn len(&self) -> usize {
        self.episodes.len()
    }

    fn make(&self, index: usize) -> adanav::Result<PyUserEnv> {
        let ep = self.episodes.get(index).ok_or_else(|| {
            CoreError::config("episodes", format!("episode index {index} out of range"))
        })?;
        let id = &ep.episode_id.0;
        let json = serde_json::to_string(ep).map_err(|e| CoreError::Env {
            episode_id: id.clone(),
            problem: e.to_string(),
        })?;
        let obj = Python::with_gil(|py| self.factory.bind(py).call1((json,)).map(|o| o.unbind()))
            .map_err(|e| env_err(&self.stash, id, e))?;
        Ok(PyUserEnv {
            obj,
            episode_id: id.clone(),
            scene_id: ep.scene_id.clone(),
            instruction: ep.instruction.instruction_text.clone(),
            max_steps: self.max_steps,
            distance: f64::INFINITY,
            pose: Pose {
                position: ep.start_position,
                heading: 0.0,
            },
            steps: 0,
            stopped: false,
            stash: self.stash.clone(),
        })
    }
}

fn summary_json(s: &EvalSummary) -> PyResult<String> {
    let metrics = match &s.report {
        Some(r) => serde_json::from_str::<serde_json::Value>(&r.metrics_json().map_err(err)?)
            .map_err(err)?,
        None => serde_json::Value::Null,
    };
    Ok(serde_json::json!({
        "ran": s.ran,
        "skipped": s.skipped,
        "wall_s": s.wall_s,
        "parse_failures": s.parse_failures,
        "slot_occupancy": s.slot_occupancy,
        "metrics": metrics,
    })
    .to_string())
}

/// The `adanav eval` run over `model` (a model adapter); on the simulator, or on the
/// envs `env_factory(episode_json)` makes. Returns the summary as JSON text.
#[pyfunction]
#[pyo3(signature = (model, episodes, out, env_factory=None, gt=None, reasoning="none", uar=None, calibration=None, modes="all", limit=None, batch=1, resume=false, seed=0, width=224, height=224, hfov_deg=None, max_steps=None, model_id="null", reasoning_text="model"))]
#[allow(clippy::too_many_arguments)]
fn evaluate_plugin(
    py: Python<'_>,
    model: Py<PyAny>,
    episodes: PathBuf,
    out: PathBuf,
    env_factory: Option<Py<PyAny>>,
    gt: Option<PathBuf>,
    reasoning: &str,
    uar: Option<PathBuf>,
    calibration: Option<PathBuf>,
    modes: &str,
    limit: Option<usize>,
    batch: usize,
    resume: bool,
    seed: u64,
    width: u32,
    height: u32,
    hfov_deg: Option<f64>,
    max_steps: Option<usize>,
    model_id: &str,
    reasoning_text: &str,
) -> PyResult<String> {
    let text = plugin_text(reasoning_text, &env_factory)?;
    let stash: Stash = Rc::default();
    let mut model = PyModel::new(py, model, stash.clone())?;
    let sim = sim_config(width, height, hfov_deg, max_steps)?;
    let (reasoning, policy, modes) = crate::policy::resolve(
        reasoning,
        uar.as_deref(),
        calibration.as_deref(),
        crate::policy::modes_named(modes)?,
    )?;
    let model_id: serde_json::Value =
        serde_json::from_str(model_id).map_err(|e| err(format!("model_id: not JSON: {e}")))?;
    let agent = AgentSpec {
        seed,
        sim,
        ..AgentSpec::new(reasoning, modes, policy)
    };
    let opts = EvalOptions {
        gt,
        limit,
        batch,
        resume,
        // The oracle's runs are marked, so their records never pass for the model's.
        ..EvalOptions::new(episodes, out, agent, text.mark_model_id(model_id))
    };
    let progress = |p: &adanav_run::EvalProgress| eprintln!("{p}");
    if let ReasoningText::Oracle { corrupt } = text {
        let mut oracle = PyOracleModel {
            inner: model,
            slots: OracleSlots::new(corrupt),
        };
        let summary = run_eval_in(&mut oracle, &opts, progress, |eps, cfg: SimEnvConfig| {
            Ok(PyOracleSource(OracleEnvSource::new(eps, cfg)?))
        })
        .map_err(|e| raise(&stash, e))?;
        return summary_json(&summary);
    }
    let summary = match env_factory {
        None => run_eval_in(&mut model, &opts, progress, |eps, cfg: SimEnvConfig| {
            Ok(PySimSource(SimEnvSource::new(eps, cfg)?))
        }),
        Some(factory) => {
            let st = stash.clone();
            run_eval_in(
                &mut model,
                &opts,
                progress,
                move |eps, cfg: SimEnvConfig| {
                    Ok(PyUserSource {
                        episodes: eps,
                        factory,
                        max_steps: cfg.agent.max_steps,
                        stash: st,
                    })
                },
            )
        }
    }
    .map_err(|e| raise(&stash, e))?;
    summary_json(&summary)
}

/// Heuristic-to-RL training of the UAR block (`adanav train`) around `model`, on the
/// simulator or the envs of `env_factory`. `config_json` is a `TrainConfig` as JSON
/// (omitted keys take their defaults); `tau0` the calibrated threshold. Returns
/// `{"iterations_done", "logs"}` as JSON text; the run directory holds the checkpoint.
#[pyfunction]
#[pyo3(signature = (model, episodes, out, config_json="{}", tau0=None, env_factory=None, resume=false, max_iterations_this_call=None, width=224, height=224, hfov_deg=None, max_steps=None, reasoning_text="model"))]
#[allow(clippy::too_many_arguments)]
fn train_plugin(
    py: Python<'_>,
    model: Py<PyAny>,
    episodes: PathBuf,
    out: PathBuf,
    config_json: &str,
    tau0: Option<f64>,
    env_factory: Option<Py<PyAny>>,
    resume: bool,
    max_iterations_this_call: Option<usize>,
    width: u32,
    height: u32,
    hfov_deg: Option<f64>,
    max_steps: Option<usize>,
    reasoning_text: &str,
) -> PyResult<String> {
    let text = plugin_text(reasoning_text, &env_factory)?;
    let stash: Stash = Rc::default();
    let mut model = PyModel::new(py, model, stash.clone())?;
    let mut cfg: TrainConfig =
        serde_json::from_str(config_json).map_err(|e| err(format!("train config: {e}")))?;
    if let Some(t) = tau0 {
        cfg.prior.tau0 = t;
    }
    cfg.validate().map_err(err)?;
    let sim = sim_config(width, height, hfov_deg, max_steps)?;
    let file = adanav_sim::read_episodes(&episodes)
        .map_err(|e| err(format!("{}: {e}", episodes.display())))?;
    let topts = TrainOptions {
        run_dir: Some(&out),
        resume,
        max_iterations_this_call,
    };
    let outcome = match (env_factory, text) {
        (_, ReasoningText::Oracle { corrupt }) => {
            // Recorded beside the block, as `adanav train --reasoning-text` does.
            std::fs::create_dir_all(&out).map_err(|e| err(format!("{}: {e}", out.display())))?;
            let file_path = out.join(REASONING_TEXT_FILE);
            std::fs::write(&file_path, format!("{text}\n"))
                .map_err(|e| err(format!("{}: {e}", file_path.display())))?;
            let source = PyOracleSource(OracleEnvSource::new(file.episodes, sim).map_err(err)?);
            let mut oracle = PyOracleModel {
                inner: model,
                slots: OracleSlots::new(corrupt),
            };
            adanav::train(&mut oracle, &source, &cfg, topts)
        }
        (None, ReasoningText::Model) => {
            let source = PySimSource(SimEnvSource::new(file.episodes, sim).map_err(err)?);
            adanav::train(&mut model, &source, &cfg, topts)
        }
        (Some(factory), ReasoningText::Model) => {
            let source = PyUserSource {
                episodes: file.episodes,
                factory,
                max_steps: sim.agent.max_steps,
                stash: stash.clone(),
            };
            adanav::train(&mut model, &source, &cfg, topts)
        }
    }
    .map_err(|e| raise(&stash, e))?;
    serde_json::to_string(&serde_json::json!({
        "iterations_done": outcome.iterations_done,
        "logs": outcome.logs,
    }))
    .map_err(err)
}

/// The action entropy H_t (Eq. 5) of one action text's token distributions: returns
/// (value, lower, upper, exact).
#[pyfunction]
#[pyo3(signature = (kind, distributions, vocab_size=0, bound="lower"))]
fn action_entropy_of(
    kind: &str,
    distributions: Vec<Vec<f32>>,
    vocab_size: usize,
    bound: &str,
) -> PyResult<(f64, f64, f64, bool)> {
    let d = self::distributions(kind, distributions, vocab_size).map_err(err)?;
    let b = match bound {
        "lower" => EntropyBound::Lower,
        "upper" => EntropyBound::Upper,
        "mid" => EntropyBound::Mid,
        other => return Err(err(format!("bound {other:?}: use lower, upper or mid"))),
    };
    let h = action_entropy(&d, b);
    Ok((h.value, h.lower, h.upper, h.exact))
}

/// The trigger alone, one decision at a time, for users who keep their own loop: the
/// entropy history, the UAR block (when the kind needs it), the prior and the fusion, with
/// the agent loop's random stream, so a sequence of entropies gets the modes
/// `adanav eval` would choose.
#[pyclass(module = "adanav._native", unsendable)]
pub struct Trigger {
    trigger: adanav::Trigger,
    modes: ModeSet,
    uar: Option<UarBlock>,
    prior: PriorConfig,
    history_cfg: HistoryConfig,
    seed: u64,
    /// The agent loop's own per-episode trigger state and decision step.
    state: TriggerState,
}

#[pymethods]
impl Trigger {
    /// `reasoning` as `adanav eval --reasoning` (none, always, every-N, random-P, prior,
    /// learned, adanav), with `uar` (a training run directory) or `calibration` (for prior).
    #[new]
    #[pyo3(signature = (reasoning="adanav", uar=None, calibration=None, modes="all", seed=0))]
    fn new(
        reasoning: &str,
        uar: Option<PathBuf>,
        calibration: Option<PathBuf>,
        modes: &str,
        seed: u64,
    ) -> PyResult<Self> {
        let (r, policy, kind) = crate::policy::resolve(
            reasoning,
            uar.as_deref(),
            calibration.as_deref(),
            crate::policy::modes_named(modes)?,
        )?;
        let modes = ModeSet::from_kind(&kind).map_err(err)?;
        // As run_eval builds it.
        let (trigger, uar, prior) = adanav_run::build_trigger(r, policy.as_ref()).map_err(err)?;
        // The history features the block was trained with.
        let history_cfg = policy
            .as_ref()
            .map_or_else(HistoryConfig::default, |p| p.history);
        Ok(Trigger {
            trigger,
            state: TriggerState::new(EntropyHistory::new(history_cfg, modes.num_outputs()), 0),
            modes,
            uar,
            prior,
            history_cfg,
            seed,
        })
    }

    /// Starts an episode: clears the history and seeds the random stream from (seed,
    /// episode id, rollout index) as the agent loop does. `instruction` feeds a block
    /// trained with progress features (its length in words is one).
    #[pyo3(signature = (episode_id, rollout_index=0, instruction=""))]
    fn begin(&mut self, episode_id: &str, rollout_index: u64, instruction: &str) {
        let hist = EntropyHistory::for_instruction(
            self.history_cfg,
            self.modes.num_outputs(),
            instruction,
        );
        let seed = adanav::rollout_seed(self.seed, episode_id, rollout_index);
        self.state = TriggerState::new(hist, seed);
    }

    /// Sizes of the UAR block's obs and instruction features (`None` without a block).
    #[getter]
    fn feature_dims(&self) -> Option<(usize, usize)> {
        self.uar.as_ref().map(|u| (u.dims().obs, u.dims().instr))
    }

    /// One decision for a draft action's entropy: the mode to reason in (`None` = act
    /// without reasoning) and p_final for the lambda-based kinds. `draft_stop`: whether the
    /// draft action is STOP, `forward_steps`: forward primitives executed since the last
    /// decision (progress features of blocks trained with them).
    #[pyo3(signature = (entropy, obs_feature=None, instruction_feature=None, draft_stop=false, forward_steps=0))]
    fn decide(
        &mut self,
        entropy: f64,
        obs_feature: Option<Vec<f32>>,
        instruction_feature: Option<Vec<f32>>,
        draft_stop: bool,
        forward_steps: u32,
    ) -> PyResult<(Option<String>, Option<Vec<f64>>)> {
        if !entropy.is_finite() || entropy < 0.0 {
            return Err(err(format!(
                "entropy {entropy}: must be a finite value >= 0 (nats)"
            )));
        }
        // Inputs are checked before the state moves, so a refused call changes nothing.
        let block = match (&self.uar, self.trigger.needs_uar()) {
            (Some(u), true) => {
                let (Some(o), Some(i)) = (&obs_feature, &instruction_feature) else {
                    return Err(err(
                        "this trigger runs the UAR block: pass obs_feature and instruction_feature",
                    ));
                };
                let d = u.dims();
                if o.len() != d.obs || i.len() != d.instr {
                    return Err(err(format!(
                        "features of {} / {} values; the UAR block was trained on {} / {}",
                        o.len(),
                        i.len(),
                        d.obs,
                        d.instr
                    )));
                }
                Some((u, o, i))
            }
            _ => None,
        };
        // The agent loop's decision step (adanav::TriggerState), one episode at a time.
        for _ in 0..forward_steps {
            self.state.note_primitive(true);
        }
        let history = self.state.observe_draft(entropy, draft_stop);
        let pi_sel = match block {
            Some((u, obs, instr)) => u
                .probs(&[UarInput {
                    history: &history,
                    obs,
                    instr,
                }])
                .map_err(err)?
                .into_iter()
                .next(),
            None => None,
        };
        let dec = self
            .state
            .decide(
                &self.trigger,
                pi_sel.as_deref(),
                &self.prior,
                self.modes.num_outputs(),
                None,
            )
            .map_err(err)?;
        let mode = self.modes.mode_at(dec.index).map(|m| m.name().to_string());
        Ok((if dec.index == 0 { None } else { mode }, dec.p_final))
    }
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(evaluate_plugin, m)?)?;
    m.add_function(wrap_pyfunction!(train_plugin, m)?)?;
    m.add_function(wrap_pyfunction!(action_entropy_of, m)?)?;
    m.add_class::<Trigger>()?;
    Ok(())
}
