//! Diagnostic: the embedded model reasoning with the *oracle's* text instead of its own
//! (`adanav eval --model embedded --reasoning-text oracle`). It measures how much a
//! reasoning text can carry: the SR of a trigger with oracle texts in context is the
//! ceiling of that trigger with generated ones, and the gap between the two is what the
//! model's generation loses. It uses privileged ground truth at evaluation time, so its
//! numbers are never results of the model; the run identity says `reasoning_text: oracle`.
//!
//! [`OracleEnvSource`] wraps the simulator envs: each observation is the RGB frame the model
//! reads plus where the oracle would speak from ([`OracleAt`]: pose, progress, distance);
//! the texts are built only at reasoning calls, by the pretraining targets' builder
//! ([`adanav_vla::oracle::oracle_texts`], camera and thresholds from
//! [`TrajectoryConfig::default`]). [`OracleReasoner`] wraps the [`EmbeddedModel`]: it passes
//! only the RGB frame on, and its `reason` inserts the oracle text of the requested mode
//! into the slot's memory ([`EmbeddedModel::insert_reasoning`]), where a generated text
//! would go. Reasoning "tokens" are then the oracle text's length (nothing is decoded).
//!
//! The dial ([`ReasoningText::Oracle`] with `corrupt` q, written `oracle:q`): each call's
//! text is the model's own generation with probability q instead of the oracle's, drawn
//! from the slot's rollout seed, so q moves the reasoner's value from the oracle's (q = 0)
//! to the model's (q = 1) with everything else fixed.
//!
//! One difference from pretraining: progress along the reference path
//! ([`progress_index`]) advances at every env step here, at every decision there; both are
//! monotone with the same 3-point window.

use std::borrow::BorrowMut;
use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use adanav::{
    ActOutput, ActRequest, EnvSource, EpisodeStart, FeatureDims, NavEnv, NavModel, ReasonOutput,
    ReasonRequest,
};
use adanav_sim::geodesic::GeodesicField;
use adanav_sim::render::Renderer;
use adanav_sim::{Action, Episode, House, Pose};

use adanav_model::sim_env::{RgbFrame, SimEnv, SimEnvConfig, SimEnvSource};
use adanav_vla::oracle::{episode_clauses, oracle_texts, progress_index, OracleInput, OracleTexts};
use adanav_vla::trajectory::{desired_heading, TrajectoryConfig};
use adanav_vla::EmbeddedModel;

/// The file in a training run directory that names the reasoning texts its rollouts used
/// when they were not the model's own (e.g. `oracle:0.5`).
pub const REASONING_TEXT_FILE: &str = "reasoning_text.txt";

/// Whose reasoning text enters the context: `model` (generated, the default), `oracle`
/// (privileged ground truth) or `oracle:q` (the oracle's, replaced by the model's own with
/// probability q per call).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum ReasoningText {
    /// The model's own generated text.
    #[default]
    Model,
    /// The oracle's text, each call's replaced by the model's own with probability
    /// `corrupt`.
    Oracle {
        /// Probability in [0, 1] that a call's text is the model's own.
        corrupt: f64,
    },
}

impl ReasoningText {
    /// Whether the oracle (privileged ground truth) writes any text.
    pub fn is_oracle(&self) -> bool {
        matches!(self, ReasoningText::Oracle { .. })
    }

    /// The identity of a run whose model is `model_id` and whose texts are these: the
    /// oracle's runs are marked (`{"model": .., "reasoning_text": "oracle:Q"}`), so their
    /// records never pass for the model's own.
    pub fn mark_model_id(&self, model_id: serde_json::Value) -> serde_json::Value {
        match self {
            ReasoningText::Model => model_id,
            other => serde_json::json!({
                "model": model_id,
                "reasoning_text": other.to_string(),
            }),
        }
    }
}

impl FromStr for ReasoningText {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || {
            format!(
                "`{s}`: use model, oracle or oracle:Q (Q in [0, 1], the probability that a call's \
                 text is the model's own)"
            )
        };
        match s {
            "model" => Ok(ReasoningText::Model),
            "oracle" => Ok(ReasoningText::Oracle { corrupt: 0.0 }),
            other => {
                let q: f64 = other
                    .strip_prefix("oracle:")
                    .ok_or_else(bad)?
                    .parse()
                    .map_err(|_| bad())?;
                if !(0.0..=1.0).contains(&q) {
                    return Err(bad());
                }
                Ok(ReasoningText::Oracle { corrupt: q })
            }
        }
    }
}

// In config files (a study's `reasoning_text`): the same words as the flag.
impl serde::Serialize for ReasoningText {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> serde::Deserialize<'de> for ReasoningText {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

impl fmt::Display for ReasoningText {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ReasoningText::Model => write!(f, "model"),
            ReasoningText::Oracle { corrupt } if *corrupt == 0.0 => write!(f, "oracle"),
            ReasoningText::Oracle { corrupt } => write!(f, "oracle:{corrupt}"),
        }
    }
}

/// The ground truth of one episode that the oracle reads, shared by its observations.
#[derive(Debug)]
struct OracleScene {
    house: Arc<House>,
    renderer: Arc<Renderer>,
    episode: Episode,
    field: Arc<GeodesicField>,
    cfg: TrajectoryConfig,
}

/// Where the agent is, for the oracle: its texts are built only when asked for
/// ([`OracleAt::texts`]), i.e. at reasoning calls, not at every env step.
#[derive(Debug, Clone)]
pub struct OracleAt {
    scene: Arc<OracleScene>,
    pose: Pose,
    progress: usize,
    distance_to_goal: f64,
}

impl OracleAt {
    /// The oracle's text in every mode at this pose (the pretraining targets' builder).
    pub fn texts(&self) -> adanav::Result<OracleTexts> {
        let sc = &self.scene;
        let pose = self.pose;
        let frame = sc
            .renderer
            .render_full(&pose, &sc.cfg.oracle_camera)
            .map_err(|e| adanav::CoreError::Env {
                episode_id: sc.episode.episode_id.0.clone(),
                problem: format!("oracle render at {pose:?}: {e}"),
            })?;
        let input = OracleInput {
            house: &sc.house,
            episode: &sc.episode,
            pose,
            frame: &frame,
            desired_heading: desired_heading(&sc.field, &pose),
            distance_to_goal: self.distance_to_goal,
            progress_index: self.progress,
        };
        Ok(oracle_texts(&input, &sc.cfg.oracle))
    }
}

/// What an oracle env observes: the model's RGB frame and where the oracle would speak from.
#[derive(Debug, Clone)]
pub struct OracleObs {
    /// The RGB frame (all the model reads).
    pub rgb: RgbFrame,
    /// The pose and progress the oracle's texts are built at.
    pub oracle: OracleAt,
}

/// A simulator env whose observations carry what the oracle needs.
#[derive(Debug)]
pub struct OracleEnv {
    inner: SimEnv,
    scene: Arc<OracleScene>,
    progress: usize,
}

impl OracleEnv {
    /// Wraps `inner`; an error names the episode when its alignment is unusable.
    pub fn new(inner: SimEnv) -> adanav::Result<OracleEnv> {
        let task = inner.task();
        episode_clauses(&task.episode)
            .map_err(|e| e.into_core("oracle", &task.episode.episode_id.0))?;
        let scene = Arc::new(OracleScene {
            house: task.house.clone(),
            renderer: inner.renderer().clone(),
            episode: task.episode.clone(),
            field: task.follower().field().clone(),
            cfg: TrajectoryConfig::default(),
        });
        Ok(OracleEnv {
            inner,
            scene,
            progress: 0,
        })
    }

    fn observe(&mut self, rgb: RgbFrame) -> OracleObs {
        let task = self.inner.task();
        let pose = task.env.pose();
        self.progress = progress_index(&task.episode, pose.position, self.progress);
        OracleObs {
            rgb,
            oracle: OracleAt {
                scene: self.scene.clone(),
                pose,
                progress: self.progress,
                distance_to_goal: task.distance_to_goal(),
            },
        }
    }
}

impl NavEnv for OracleEnv {
    type Obs = OracleObs;

    fn episode_id(&self) -> &str {
        self.inner.episode_id()
    }

    fn scene_id(&self) -> &str {
        self.inner.scene_id()
    }

    fn instruction(&self) -> &str {
        self.inner.instruction()
    }

    fn reset(&mut self) -> adanav::Result<OracleObs> {
        let rgb = self.inner.reset()?;
        self.progress = 0;
        Ok(self.observe(rgb))
    }

    fn step(&mut self, action: Action) -> adanav::Result<(OracleObs, bool)> {
        let (rgb, done) = self.inner.step(action)?;
        Ok((self.observe(rgb), done))
    }

    fn distance_to_goal(&self) -> f64 {
        self.inner.distance_to_goal()
    }

    fn pose(&self) -> Pose {
        self.inner.pose()
    }

    fn stop_called(&self) -> bool {
        self.inner.stop_called()
    }

    fn steps_taken(&self) -> u32 {
        self.inner.steps_taken()
    }
}

/// [`SimEnvSource`] with oracle observations.
#[derive(Debug)]
pub struct OracleEnvSource {
    inner: SimEnvSource,
}

impl OracleEnvSource {
    /// Envs over `episodes` (see [`SimEnvSource::new`]).
    pub fn new(episodes: Vec<Episode>, cfg: SimEnvConfig) -> adanav::Result<OracleEnvSource> {
        Ok(OracleEnvSource {
            inner: SimEnvSource::new(episodes, cfg)?,
        })
    }

    /// Envs over an episodes file (see [`SimEnvSource::from_file`]).
    pub fn from_file(path: &std::path::Path, cfg: SimEnvConfig) -> adanav::Result<OracleEnvSource> {
        Ok(OracleEnvSource {
            inner: SimEnvSource::from_file(path, cfg)?,
        })
    }
}

impl EnvSource for OracleEnvSource {
    type Env = OracleEnv;

    fn len(&self) -> usize {
        self.inner.len()
    }

    fn make(&self, index: usize) -> adanav::Result<OracleEnv> {
        OracleEnv::new(self.inner.make(index)?)
    }
}

/// Per slot, what a reasoner with the oracle's texts keeps: where the slot's newest
/// observation was taken, and under `oracle:Q` which calls get the model's own text (one
/// stream per slot, seeded by the episode's rollout seed apart from the model's sampling
/// stream, one draw per call, always drawn so that the streams do not depend on Q). Shared
/// by every wrapper that puts the oracle's texts into a model's context.
#[derive(Debug, Clone, Default)]
pub struct OracleSlots {
    corrupt: f64,
    latest: Vec<Option<OracleAt>>,
    coins: Vec<ChaCha8Rng>,
}

impl OracleSlots {
    /// Slots whose calls are the model's own with probability `corrupt` (clamped to [0, 1]).
    pub fn new(corrupt: f64) -> OracleSlots {
        OracleSlots {
            corrupt: corrupt.clamp(0.0, 1.0),
            latest: Vec::new(),
            coins: Vec::new(),
        }
    }

    /// Restarts `slot` for an episode with rollout seed `seed`.
    pub fn begin(&mut self, slot: usize, seed: u64) {
        if self.latest.len() <= slot {
            self.latest.resize(slot + 1, None);
            self.coins
                .resize_with(slot + 1, || ChaCha8Rng::seed_from_u64(0));
        }
        self.latest[slot] = None;
        self.coins[slot] = ChaCha8Rng::seed_from_u64(seed ^ 0x6f72_6163_6c65_7131);
    }

    /// Keeps where `slot`'s newest observation was taken.
    pub fn keep(&mut self, slot: usize, at: &OracleAt) {
        if let Some(l) = self.latest.get_mut(slot) {
            *l = Some(at.clone());
        }
    }

    /// Whether `slot`'s next call gets the model's own text.
    pub fn own(&mut self, slot: usize) -> bool {
        let u: f64 = self.coins.get_mut(slot).map_or(1.0, |c| c.random());
        u < self.corrupt
    }

    /// The oracle's text in `mode` at `slot`'s newest observation.
    pub fn text(&self, slot: usize, mode: adanav_eval::ReasoningMode) -> adanav::Result<String> {
        let at = self
            .latest
            .get(slot)
            .and_then(|l| l.as_ref())
            .ok_or_else(|| {
                adanav::CoreError::invariant(format!(
                    "reason: slot {slot} reasons before any observation"
                ))
            })?;
        Ok(at.texts()?.get(mode).to_string())
    }
}

/// The embedded model with the oracle's reasoning texts in place of its own; `B` is the
/// model or a borrow of it (a study lends its model for one run).
#[derive(Debug)]
pub struct OracleReasoner<B = EmbeddedModel> {
    model: B,
    /// Newest observations and coins, per slot.
    slots: OracleSlots,
}

impl<B: BorrowMut<EmbeddedModel>> OracleReasoner<B> {
    /// Wraps `model`: every call's text is the oracle's.
    pub fn new(model: B) -> OracleReasoner<B> {
        OracleReasoner::with_corruption(model, 0.0)
    }

    /// Wraps `model`: each call's text is the model's own with probability `corrupt`
    /// (clamped to [0, 1]), else the oracle's.
    pub fn with_corruption(model: B, corrupt: f64) -> OracleReasoner<B> {
        OracleReasoner {
            model,
            slots: OracleSlots::new(corrupt),
        }
    }

    /// The wrapped model.
    pub fn inner(&self) -> &EmbeddedModel {
        self.model.borrow()
    }

    fn model(&mut self) -> &mut EmbeddedModel {
        self.model.borrow_mut()
    }

    /// Keeps every request's ground truth and returns the requests as the inner model's
    /// (RGB only).
    fn keep_all<'a>(
        &mut self,
        requests: &[ActRequest<'a, OracleObs>],
    ) -> Vec<ActRequest<'a, RgbFrame>> {
        for r in requests {
            self.slots.keep(r.slot, &r.obs.oracle);
        }
        requests
            .iter()
            .map(|r| ActRequest {
                slot: r.slot,
                obs: &r.obs.rgb,
            })
            .collect()
    }
}

impl<B: BorrowMut<EmbeddedModel>> NavModel for OracleReasoner<B> {
    type Obs = OracleObs;

    fn feature_dims(&self) -> FeatureDims {
        self.inner().feature_dims()
    }

    fn begin(&mut self, slot: usize, episode: &EpisodeStart) -> adanav::Result<()> {
        self.model().begin(slot, episode)?;
        self.slots.begin(slot, episode.seed);
        Ok(())
    }

    fn act(&mut self, requests: &[ActRequest<'_, OracleObs>]) -> adanav::Result<Vec<ActOutput>> {
        let inner = self.keep_all(requests);
        self.model().act(&inner)
    }

    fn reason(&mut self, requests: &[ReasonRequest]) -> adanav::Result<Vec<ReasonOutput>> {
        let own: Vec<bool> = requests.iter().map(|r| self.slots.own(r.slot)).collect();
        let own_requests: Vec<ReasonRequest> = requests
            .iter()
            .zip(&own)
            .filter(|(_, o)| **o)
            .map(|(r, _)| *r)
            .collect();
        let mut generated = if own_requests.is_empty() {
            Vec::new()
        } else {
            self.model().reason(&own_requests)?
        }
        .into_iter();
        requests
            .iter()
            .zip(own)
            .map(|(r, own)| {
                if own {
                    return generated.next().ok_or_else(|| adanav::CoreError::Model {
                        call: "reason",
                        episode_id: String::new(),
                        problem: "the model returned fewer texts than it was asked for".into(),
                        source: None,
                    });
                }
                let t0 = std::time::Instant::now();
                let text = self.slots.text(r.slot, r.mode)?;
                let tokens = self
                    .model()
                    .insert_reasoning(r.slot, r.mode, &text)
                    .map_err(|e| e.into_core("reason", &format!("slot {}", r.slot)))?;
                Ok(ReasonOutput {
                    text,
                    tokens,
                    wall_ms: t0.elapsed().as_secs_f64() * 1e3,
                })
            })
            .collect()
    }

    fn observe(&mut self, slot: usize, obs: &OracleObs) -> adanav::Result<()> {
        self.slots.keep(slot, &obs.oracle);
        self.model().observe(slot, &obs.rgb)
    }

    fn observe_all(&mut self, requests: &[ActRequest<'_, OracleObs>]) -> adanav::Result<()> {
        let inner = self.keep_all(requests);
        self.model().observe_all(&inner)
    }

    fn end(&mut self, slots: &[usize]) -> adanav::Result<()> {
        self.model().end(slots)
    }
}

#[cfg(test)]
mod tests {
    use super::ReasoningText;

    #[test]
    fn reasoning_text_parses_and_prints_back() {
        for (s, want) in [
            ("model", ReasoningText::Model),
            ("oracle", ReasoningText::Oracle { corrupt: 0.0 }),
            ("oracle:0.5", ReasoningText::Oracle { corrupt: 0.5 }),
            ("oracle:1", ReasoningText::Oracle { corrupt: 1.0 }),
        ] {
            let got: ReasoningText = s.parse().unwrap();
            assert_eq!(got, want, "{s}");
            assert_eq!(got.to_string().parse::<ReasoningText>().unwrap(), want);
        }
        assert_eq!(ReasoningText::Oracle { corrupt: 0.0 }.to_string(), "oracle");
        for bad in ["oracle:1.5", "oracle:-0.1", "oracle:x", "oracl", ""] {
            let e = bad.parse::<ReasoningText>().unwrap_err();
            assert!(e.contains("oracle:Q"), "{bad}: {e}");
        }
        assert!(!ReasoningText::Model.is_oracle());
        assert!(ReasoningText::Oracle { corrupt: 1.0 }.is_oracle());
    }
}
