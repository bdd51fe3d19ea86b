//! The simulator as an [`adanav::NavEnv`]: one [`NavTask`] (episode, house, geodesic goal
//! fields) plus a [`Renderer`] shared by every episode of the same scene. Observations are
//! RGB only ([`RgbFrame`], rendered with `Renderer::render_rgb`): the privileged depth and
//! semantic channels never reach a model. Model-agnostic, so the HTTP backend and the
//! embedded model use the same adapter.
//!
//! [`SimEnvSource`] reads an episodes file (R2R-CE / RxR-CE schema) and builds each scene's
//! house and renderer once, shared through `Arc` by the envs it makes; goal fields are shared
//! through one [`GeodesicCache`].

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use adanav::{CoreError, EnvSource, NavEnv};
use adanav_sim::config::AgentConfig;
use adanav_sim::geodesic::GeodesicCache;
use adanav_sim::housegen::HouseConfig;
use adanav_sim::render::{Camera, Renderer};
use adanav_sim::scene::house_for_episode_scene;
use adanav_sim::task::NavTask;
use adanav_sim::{Action, Episode, House, Pose};

/// An RGB8 frame (row-major, `width * height * 3` bytes): all a model may see.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbFrame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// RGB8 bytes, row-major.
    pub rgb: Vec<u8>,
}

impl RgbFrame {
    /// The RGB view of `camera` at `pose` (the only channel a model reads).
    pub fn render(
        renderer: &Renderer,
        pose: &Pose,
        camera: &Camera,
    ) -> adanav_sim::Result<RgbFrame> {
        let mut rgb = vec![0u8; camera.pixels() * 3];
        renderer.render_rgb(pose, camera, &mut rgb)?;
        Ok(RgbFrame {
            width: camera.width,
            height: camera.height,
            rgb,
        })
    }

    /// An all-black frame (NaVILA's history padding).
    pub fn black(width: u32, height: u32) -> RgbFrame {
        RgbFrame {
            width,
            height,
            rgb: vec![0; width as usize * height as usize * 3],
        }
    }
}

/// Settings of the simulator envs (serialised field by field into a run's identity).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SimEnvConfig {
    /// Agent (step, turn angle, radius, max steps; default: VLN-CE R2R).
    pub agent: AgentConfig,
    /// Camera (default: 224 x 224, HFOV 90 deg).
    pub camera: Camera,
}

fn env_err(episode_id: &str, problem: impl std::fmt::Display) -> CoreError {
    CoreError::Env {
        episode_id: episode_id.to_string(),
        problem: problem.to_string(),
    }
}

/// One simulator episode.
#[derive(Debug)]
pub struct SimEnv {
    task: NavTask,
    renderer: Arc<Renderer>,
    camera: Camera,
    episode_id: String,
    instruction: String,
}

impl SimEnv {
    /// An env over a validated task, rendering with `renderer` (built from the task's house).
    pub fn new(task: NavTask, renderer: Arc<Renderer>, camera: Camera) -> SimEnv {
        SimEnv {
            episode_id: task.episode.episode_id.0.clone(),
            instruction: task.episode.instruction.instruction_text.clone(),
            task,
            renderer,
            camera,
        }
    }

    /// The underlying task (episode, house, goal fields).
    pub fn task(&self) -> &NavTask {
        &self.task
    }

    /// The renderer of the task's house (its privileged channels serve diagnostics only).
    pub fn renderer(&self) -> &Arc<Renderer> {
        &self.renderer
    }

    fn render(&self) -> adanav::Result<RgbFrame> {
        RgbFrame::render(&self.renderer, &self.task.env.pose(), &self.camera)
            .map_err(|e| env_err(&self.episode_id, e))
    }
}

impl NavEnv for SimEnv {
    type Obs = RgbFrame;

    fn episode_id(&self) -> &str {
        &self.episode_id
    }

    fn scene_id(&self) -> &str {
        &self.task.episode.scene_id
    }

    fn instruction(&self) -> &str {
        &self.instruction
    }

    fn reset(&mut self) -> adanav::Result<RgbFrame> {
        self.task
            .reset()
            .map_err(|e| env_err(&self.episode_id, e))?;
        self.render()
    }

    fn step(&mut self, action: Action) -> adanav::Result<(RgbFrame, bool)> {
        let out = self
            .task
            .env
            .step(action)
            .map_err(|e| env_err(&self.episode_id, e))?;
        Ok((self.render()?, out.done))
    }

    fn distance_to_goal(&self) -> f64 {
        self.task.distance_to_goal()
    }

    fn pose(&self) -> Pose {
        self.task.env.pose()
    }

    fn stop_called(&self) -> bool {
        self.task.env.stopped()
    }

    fn steps_taken(&self) -> u32 {
        self.task.env.steps_taken() as u32
    }
}

/// Envs over the episodes of a file; houses and renderers built once per scene.
#[derive(Debug)]
pub struct SimEnvSource {
    episodes: Vec<Episode>,
    scenes: BTreeMap<String, (Arc<House>, Arc<Renderer>)>,
    fields: GeodesicCache,
    cfg: SimEnvConfig,
}

impl SimEnvSource {
    /// Envs over `episodes` (every scene must be a generated `gen/<seed>` scene; the error
    /// names the first episode whose scene cannot be built).
    pub fn new(episodes: Vec<Episode>, cfg: SimEnvConfig) -> adanav::Result<SimEnvSource> {
        cfg.camera
            .validate()
            .map_err(|e| CoreError::config("camera", e.to_string()))?;
        let house_cfg = HouseConfig::default();
        let mut scenes = BTreeMap::new();
        for ep in &episodes {
            if scenes.contains_key(&ep.scene_id) {
                continue;
            }
            let house = house_for_episode_scene(&ep.scene_id, &ep.episode_id.0, &house_cfg)
                .map_err(|e| env_err(&ep.episode_id.0, e))?;
            let renderer = Arc::new(Renderer::new(&house));
            scenes.insert(ep.scene_id.clone(), (Arc::new(house), renderer));
        }
        Ok(SimEnvSource {
            episodes,
            scenes,
            fields: GeodesicCache::default(),
            cfg,
        })
    }

    /// Envs over the episodes of an episodes file (`.json` or `.json.gz`).
    pub fn from_file(path: &Path, cfg: SimEnvConfig) -> adanav::Result<SimEnvSource> {
        let file = adanav_sim::read_episodes(path).map_err(|e| CoreError::Env {
            episode_id: String::new(),
            problem: format!("reading {}: {e}", path.display()),
        })?;
        SimEnvSource::new(file.episodes, cfg)
    }

    /// The episodes, in file order.
    pub fn episodes(&self) -> &[Episode] {
        &self.episodes
    }

    /// Number of distinct scenes (houses built).
    pub fn num_scenes(&self) -> usize {
        self.scenes.len()
    }
}

impl EnvSource for SimEnvSource {
    type Env = SimEnv;

    fn len(&self) -> usize {
        self.episodes.len()
    }

    fn make(&self, index: usize) -> adanav::Result<SimEnv> {
        let ep = self.episodes.get(index).ok_or_else(|| {
            env_err(
                "",
                format!(
                    "episode index {index} out of range 0..{}",
                    self.episodes.len()
                ),
            )
        })?;
        let (house, renderer) = self
            .scenes
            .get(&ep.scene_id)
            .ok_or_else(|| env_err(&ep.episode_id.0, "scene not prepared"))?;
        let task = NavTask::new(ep, house.clone(), self.cfg.agent, Some(&self.fields))
            .map_err(|e| env_err(&ep.episode_id.0, e))?;
        Ok(SimEnv::new(task, renderer.clone(), self.cfg.camera))
    }
}
