//! Expert trajectories with DAgger-style perturbations, labelled by the oracle: the training
//! data of the embedded model.
//!
//! At each decision the shortest-path follower (habitat's `ShortestPathFollower`, see
//! `adanav_sim::follower`) is simulated on clones to get its next macro-action, 1-3
//! identical primitives written as NaVILA text (`move forward 75 cm`, `turn left 30
//! degrees`, `stop`; parsed back by [`adanav_model::parse`]), and the oracle writes the reasoning
//! texts of that pose. With an episode's noise probability the agent executes a uniformly
//! random non-stop macro instead while the label stays the expert's, so the data visits
//! states off the expert's path and labels them with the recovery action (DAgger, Ross et
//! al. 2011, with the expert as the labelling policy; NaVILA/VLN-CE use the same idea with
//! the oracle as the teacher). After a perturbation the follower replans from the new pose.
//!
//! DAgger proper (Ross et al. 2011, iteration i >= 1): with a [`RolloutPolicy`] (a trained
//! checkpoint, see `EmbeddedPolicy`) and an episode's `policy_levels` share beta, a decision
//! executes the *learner's* macro with probability beta, so the data covers the states the
//! model itself reaches (drifted off the path, past the goal), every one labelled with the
//! expert's macro and the oracle texts there. Random perturbations alone visit states the
//! model rarely reaches and miss the ones it does (measured: at 74 % of the trained model's
//! reasoning poses it was off the reference path, yet it wrote "on track" at 97 % of them).
//! Two stop rules keep the labels useful: when the expert stops, the stop is executed (the
//! episode ends at a true goal pose); when only the learner stops, the expert's macro is
//! executed instead, so the premature stop is labelled and the episode goes on. Where the
//! expert stops is `stop_radius` (default one step, 0.25 m, as `NavTask::follower`): the
//! committed model's third phase uses 1.5 m, which lifted its val_unseen SR from 18 to 36 %.
//!
//! Determinism: the noise level and perturbations of an episode come from a ChaCha8 stream
//! keyed by `(seed, episode index)`, the learner's share and its coin flips from a second
//! stream (so configs without a learner give the trajectories they always gave); rendering,
//! collision, the follower and the greedy learner are pure, so the same seed and config give
//! equal trajectories on any thread count.

use std::collections::BTreeMap;
use std::sync::Arc;

use adanav_sim::config::AgentConfig;
use adanav_sim::env::Env;
use adanav_sim::follower::ShortestPathFollower;
use adanav_sim::geodesic::{GeodesicCache, GeodesicField};
use adanav_sim::housegen::HouseConfig;
use adanav_sim::render::{Camera, Renderer};
use adanav_sim::scene::house_for_episode_scene;
use adanav_sim::task::NavTask;
use adanav_sim::{Action, Episode, House, Pose};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::oracle::{
    episode_clauses, normalize_text, oracle_texts, progress_index, OracleConfig, OracleInput,
    OracleTexts, NEAR_GOAL,
};
use adanav_model::error::{ModelError, Result};
use adanav_model::sim_env::RgbFrame;

/// Most identical primitives one macro-action holds (NaVILA's 75 cm / 45 degrees).
pub const MAX_REPEAT: usize = 3;

/// Settings of the rollouts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrajectoryConfig {
    /// Per-episode perturbation probabilities, one picked uniformly per episode: the chance
    /// that a decision executes a random macro instead of the expert's (the label stays the
    /// expert's), fractions in [0, 1] (default: [0.0, 0.1, 0.2, 0.3]).
    pub noise_levels: Vec<f64>,
    /// Per-episode learner shares beta, one picked uniformly per episode: the chance that a
    /// decision not perturbed by noise executes the [`RolloutPolicy`]'s macro instead of the
    /// expert's, fractions in [0, 1] (default: [0.0], the expert only). Anything but zeros
    /// needs a policy (`policy_from` in the pretraining config).
    pub policy_levels: Vec<f64>,
    /// Most decisions (macro-actions) per episode (default: 120).
    pub max_decisions: usize,
    /// Geodesic distance to the goal (metres) below which the expert stops, in (0, 3)
    /// (default: unset, one forward step as in [`NavTask::follower`]). A wider radius labels
    /// STOP at every decision pose near the goal rather than at the single pose that ends
    /// the reference path: success is scored within 3 m, and a small model cannot tell
    /// 0.25 m from 1 m in a 64 x 64 frame, so the one-pose label teaches it to walk on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stop_radius: Option<f64>,
    /// Camera of the privileged oracle render (default: 64 x 64, HFOV 90 deg, 1.25 m).
    pub oracle_camera: Camera,
    /// Oracle thresholds (default: [`OracleConfig::default`]).
    pub oracle: OracleConfig,
}

impl Default for TrajectoryConfig {
    fn default() -> Self {
        TrajectoryConfig {
            noise_levels: vec![0.0, 0.1, 0.2, 0.3],
            policy_levels: vec![0.0],
            max_decisions: 120,
            stop_radius: None,
            oracle_camera: Camera::with_size(64, 64),
            oracle: OracleConfig::default(),
        }
    }
}

impl TrajectoryConfig {
    fn validate(&self, episode_id: &str) -> Result<()> {
        let bad = |problem: String| ModelError::Data {
            episode_id: episode_id.to_string(),
            problem,
        };
        if self.noise_levels.is_empty()
            || self.noise_levels.iter().any(|p| !(0.0..=1.0).contains(p))
        {
            return Err(bad(format!(
                "trajectory config noise_levels {:?}: give at least one probability in [0, 1]",
                self.noise_levels
            )));
        }
        if self.policy_levels.is_empty()
            || self.policy_levels.iter().any(|p| !(0.0..=1.0).contains(p))
        {
            return Err(bad(format!(
                "trajectory config policy_levels {:?}: give at least one share in [0, 1]",
                self.policy_levels
            )));
        }
        if let Some(r) = self.stop_radius {
            if !(r > 0.0 && r < NEAR_GOAL) {
                return Err(bad(format!(
                    "trajectory config stop_radius {r}: give metres in (0, {NEAR_GOAL}) (the \
                     success radius), or leave it out for one forward step"
                )));
            }
        }
        self.oracle_camera
            .validate()
            .map_err(|e| bad(format!("trajectory config oracle_camera: {e}")))
    }
}

/// Who chose a decision's executed macro.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Executor {
    /// The expert (the label was executed).
    #[default]
    Expert,
    /// A random perturbation macro.
    Noise,
    /// The learner ([`RolloutPolicy`]).
    Policy,
}

/// The learner of DAgger: a policy whose macros a rollout may execute (see the module doc).
/// `Sync`, because episodes roll out in parallel; each episode gets its own [`PolicyEpisode`].
pub trait RolloutPolicy: Sync {
    /// The camera of the RGB frames it reads.
    fn camera(&self) -> Camera;
    /// Starts an episode (its own context; `seed` for a sampling policy).
    fn start(
        &self,
        episode_id: &str,
        instruction: &str,
        seed: u64,
    ) -> Result<Box<dyn PolicyEpisode + '_>>;
}

/// One episode of a [`RolloutPolicy`]. The rollout calls [`PolicyEpisode::decide`] at every
/// decision pose and [`PolicyEpisode::observe`] at the poses inside a macro, as the agent
/// loop calls a model's `act` and `observe`, whoever chose the macro.
pub trait PolicyEpisode {
    /// Sees the frame of a pose at which no decision is taken.
    fn observe(&mut self, frame: &RgbFrame) -> Result<()>;
    /// The macro it would execute at the pose of `frame` (1-3 identical primitives, or
    /// `[Stop]`; empty when its output did not parse).
    fn decide(&mut self, frame: &RgbFrame) -> Result<Vec<Action>>;
}

/// One decision of a rollout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    /// Index into [`Trajectory::poses`] of the pose this decision is made at.
    pub pose_index: usize,
    /// The expert's macro as action text (the label).
    pub action_text: String,
    /// The macro actually executed (differs from the label when the noise fired or the
    /// learner acted).
    pub executed_text: String,
    /// Who chose the executed macro.
    #[serde(default)]
    pub executor: Executor,
    /// The oracle's reasoning texts at the pose.
    pub oracle: OracleTexts,
}

/// One rollout of one episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// Index of the episode in its source.
    pub episode_index: usize,
    /// Episode id.
    pub episode_id: String,
    /// The instruction, [`normalize_text`]ed.
    pub instruction: String,
    /// The reset pose, then the pose after every env step (queued primitives included).
    pub poses: Vec<Pose>,
    /// The decisions, in order.
    pub decisions: Vec<Decision>,
    /// Per pose (same length as `poses`): the expert's next primitive there, where it is
    /// known: at every decision pose and inside the expert's own macros (the primitive it
    /// executed next); `None` inside perturbation macros and at the final pose of an
    /// episode that did not stop. Dense labels for the auxiliary action loss.
    pub pose_labels: Vec<Option<Action>>,
    /// The episode's perturbation probability.
    pub noise: f64,
    /// The episode's learner share beta (0 without a learner).
    #[serde(default)]
    pub policy_share: f64,
    /// The agent called STOP within 3 m (geodesic) of the goal.
    pub success: bool,
}

/// NaVILA action text of a macro of 1-3 identical primitives: `move forward 25|50|75 cm`,
/// `turn left|right 15|30|45 degrees`, `stop`. Never panics: an empty macro or one holding
/// STOP is `stop`, and a mixed or longer one (a caller bug, caught by a debug assertion) is
/// written from its first primitive with the count clamped to 1-3.
pub fn macro_text(actions: &[Action]) -> String {
    debug_assert!(
        !actions.is_empty()
            && actions.len() <= MAX_REPEAT
            && actions.iter().all(|a| *a == actions[0]),
        "not a macro: {actions:?}"
    );
    let n = actions.len().clamp(1, MAX_REPEAT);
    match actions.first() {
        None | Some(Action::Stop) => "stop".to_string(),
        Some(Action::MoveForward) => format!("move forward {} cm", 25 * n),
        Some(Action::TurnLeft) => format!("turn left {} degrees", 15 * n),
        Some(Action::TurnRight) => format!("turn right {} degrees", 15 * n),
    }
}

/// The expert's next macro from `env`'s pose: the follower simulated on clones for up to 3
/// identical primitives; `[Stop]` when it stops. Empty when the episode is already over.
pub fn expert_macro(env: &Env, follower: &ShortestPathFollower) -> Vec<Action> {
    expert_macro_state(env, follower).0
}

/// [`expert_macro`] plus the follower's state after executing exactly that macro (the state
/// before the look-ahead call that ended the macro is restored, so the follower is as if it
/// had only been asked at the poses it acted from).
fn expert_macro_state(
    env: &Env,
    follower: &ShortestPathFollower,
) -> (Vec<Action>, ShortestPathFollower) {
    let mut env = env.clone();
    let mut f = follower.clone();
    let mut out: Vec<Action> = Vec::new();
    while out.len() < MAX_REPEAT && !env.is_done() {
        let before = f.clone();
        let a = f.next_action(&env.pose());
        if out.first().is_some_and(|&first| first != a) {
            f = before;
            break;
        }
        out.push(a);
        if a == Action::Stop {
            break;
        }
        match env.step(a) {
            Ok(step) if step.collided => f.notify_collision(),
            Ok(_) => {}
            Err(_) => break, // unreachable: done was checked
        }
    }
    (out, f)
}

/// Direction the geodesic shortest path leaves `pose` in, radians ([`Pose::heading`]
/// convention), aimed like the follower: at the farthest of the next waypoints that the
/// agent's disc can reach in a straight line. `pose.heading` at the goal or when the goal is
/// unreachable (no preferred direction).
pub fn desired_heading(field: &GeodesicField, pose: &Pose) -> f64 {
    let p = pose.position;
    let here = [p[0], p[2]];
    let path: Vec<[f64; 2]> = field
        .shortest_path(p)
        .iter()
        .map(|q| [q[0], q[2]])
        .filter(|q| (q[0] - here[0]).powi(2) + (q[1] - here[1]).powi(2) > 1e-12)
        .collect();
    let Some(&first) = path.first() else {
        return pose.heading;
    };
    let col = field.collider();
    let t = path[..path.len().min(MAX_REPEAT + 1)]
        .iter()
        .rev()
        .find(|q| col.segment_free(here, **q))
        .copied()
        .unwrap_or(first);
    // Heading h faces [-sin h, -cos h] on the x-z plane.
    (-(t[0] - here[0])).atan2(-(t[1] - here[1]))
}

fn random_macro(rng: &mut ChaCha8Rng) -> Vec<Action> {
    let a = [Action::MoveForward, Action::TurnLeft, Action::TurnRight][rng.random_range(0..3)];
    vec![a; rng.random_range(1..=MAX_REPEAT)]
}

/// A learner macro as the rollout may execute it: 1-3 identical primitives (a longer queue,
/// as a non-NaVILA parser may give, is cut to its first macro); empty if unparsed.
fn as_macro(actions: Vec<Action>) -> Vec<Action> {
    let Some(&first) = actions.first() else {
        return actions;
    };
    if first == Action::Stop {
        return vec![Action::Stop];
    }
    actions
        .into_iter()
        .take_while(|&a| a == first)
        .take(MAX_REPEAT)
        .collect()
}

/// The learner's frame of `pose` (an error names the episode).
fn learner_frame(
    renderer: &Renderer,
    camera: &Camera,
    pose: &Pose,
    episode_id: &str,
) -> Result<RgbFrame> {
    RgbFrame::render(renderer, pose, camera).map_err(|e| ModelError::Data {
        episode_id: episode_id.to_string(),
        problem: format!("learner render at {pose:?}: {e}"),
    })
}

/// Roll out `task`'s episode from its start (the task is reset), labelling every decision
/// with the expert's macro and the oracle's texts (see the module doc), executing the
/// expert's, a random or `policy`'s macro. `renderer` must be built from the task's house.
/// Errors (naming the episode) for a bad config or alignment, a config that asks for a
/// learner without one, or a render or policy failure.
pub fn rollout(
    task: &mut NavTask,
    renderer: &Renderer,
    cfg: &TrajectoryConfig,
    episode_index: usize,
    seed: u64,
    policy: Option<&dyn RolloutPolicy>,
) -> Result<Trajectory> {
    let episode_id = task.episode.episode_id.0.clone();
    let data_err = |problem: String| ModelError::Data {
        episode_id: episode_id.clone(),
        problem,
    };
    cfg.validate(&episode_id)?;
    if policy.is_none() && cfg.policy_levels.iter().any(|&p| p > 0.0) {
        return Err(data_err(format!(
            "trajectory config policy_levels {:?} ask for a learner but none was given: set \
             policy_from (a checkpoint directory) in the pretraining config, or policy_levels = [0.0]",
            cfg.policy_levels
        )));
    }
    episode_clauses(&task.episode)?;
    task.reset()
        .map_err(|e| data_err(format!("reset failed: {e}")))?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(episode_index as u64);
    let noise = cfg.noise_levels[rng.random_range(0..cfg.noise_levels.len())];
    // The learner's own stream: adding a learner leaves the noise draws as they were.
    let mut prng = ChaCha8Rng::seed_from_u64(seed ^ 0x5851_f42d_4c95_7f2d);
    prng.set_stream(episode_index as u64);
    let share = cfg.policy_levels[prng.random_range(0..cfg.policy_levels.len())];
    let instruction = normalize_text(&task.episode.instruction.instruction_text);
    let mut learner = match policy {
        Some(p) if share > 0.0 => {
            let s = seed ^ (episode_index as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
            Some((p.start(&episode_id, &instruction, s)?, p.camera()))
        }
        _ => None,
    };
    let mut follower = match cfg.stop_radius {
        Some(r) => task.follower_with_stop_radius(r),
        None => task.follower(),
    };
    let mut poses = vec![task.env.pose()];
    let mut pose_labels: Vec<Option<Action>> = vec![None];
    let mut decisions = Vec::new();
    let mut progress = 0;
    while !task.env.is_done() && decisions.len() < cfg.max_decisions {
        let pose = task.env.pose();
        progress = progress_index(&task.episode, pose.position, progress);
        let (expert, expert_follower) = expert_macro_state(&task.env, &follower);
        let frame = renderer
            .render_full(&pose, &cfg.oracle_camera)
            .map_err(|e| data_err(format!("oracle render at {pose:?}: {e}")))?;
        let input = OracleInput {
            house: &task.house,
            episode: &task.episode,
            pose,
            frame: &frame,
            desired_heading: desired_heading(follower.field(), &pose),
            distance_to_goal: task.distance_to_goal(),
            progress_index: progress,
        };
        let oracle = oracle_texts(&input, &cfg.oracle);
        // The learner decides at every decision pose (its context must see each one).
        let proposed = match learner.as_mut() {
            Some((l, camera)) => {
                as_macro(l.decide(&learner_frame(renderer, camera, &pose, &episode_id)?)?)
            }
            None => Vec::new(),
        };
        let perturbed = noise > 0.0 && rng.random_bool(noise);
        let use_learner = learner.is_some() && prng.random_bool(share);
        let expert_stops = expert.first() == Some(&Action::Stop);
        let (executed, executor) = if perturbed {
            (random_macro(&mut rng), Executor::Noise)
        } else if use_learner
            && !expert_stops
            && !proposed.is_empty()
            && proposed[0] != Action::Stop
        {
            (proposed, Executor::Policy)
        } else {
            (expert.clone(), Executor::Expert)
        };
        if let (Some(l), Some(&first)) = (pose_labels.last_mut(), expert.first()) {
            *l = Some(first);
        }
        decisions.push(Decision {
            pose_index: poses.len() - 1,
            action_text: macro_text(&expert),
            executed_text: macro_text(&executed),
            executor,
            oracle,
        });
        let off_expert = executor != Executor::Expert;
        for (k, &a) in executed.iter().enumerate() {
            if task.env.is_done() {
                break;
            }
            task.env
                .step(a)
                .map_err(|e| data_err(format!("step {a:?}: {e}")))?;
            let p = task.env.pose();
            poses.push(p);
            // Inside the expert's own macro its next primitive is the next one it executes.
            pose_labels.push(if off_expert {
                None
            } else {
                executed.get(k + 1).copied()
            });
            if let Some((l, camera)) = learner.as_mut() {
                if k + 1 < executed.len() && !task.env.is_done() {
                    l.observe(&learner_frame(renderer, camera, &p, &episode_id)?)?;
                }
            }
        }
        if off_expert {
            // Replan from where the perturbation left the agent (also covers collisions).
            follower.notify_collision();
        } else {
            // The clone saw the very same steps and collisions.
            follower = expert_follower;
        }
    }
    let success = task.env.stopped() && task.distance_to_goal() < NEAR_GOAL;
    Ok(Trajectory {
        episode_index,
        episode_id: episode_id.clone(),
        instruction,
        poses,
        decisions,
        pose_labels,
        noise,
        policy_share: if learner.is_some() { share } else { 0.0 },
        success,
    })
}

/// A prepared scene: its house and renderer.
type Scene = (Arc<House>, Arc<Renderer>);

/// Episodes with their houses and renderers (built once per scene) and shared goal fields:
/// what [`rollouts`] draws tasks from.
#[derive(Debug)]
pub struct RolloutSource {
    episodes: Vec<Episode>,
    scenes: BTreeMap<String, Scene>,
    fields: GeodesicCache,
    agent: AgentConfig,
}

impl RolloutSource {
    /// A source over `episodes` (generated `gen/<seed>` scenes built with `house`) for the
    /// agent `agent`; the error names the first episode whose scene cannot be built.
    pub fn new(episodes: Vec<Episode>, agent: AgentConfig, house: &HouseConfig) -> Result<Self> {
        let mut scenes = BTreeMap::new();
        for ep in &episodes {
            if scenes.contains_key(&ep.scene_id) {
                continue;
            }
            let h =
                house_for_episode_scene(&ep.scene_id, &ep.episode_id.0, house).map_err(|e| {
                    ModelError::Data {
                        episode_id: ep.episode_id.0.clone(),
                        problem: e.to_string(),
                    }
                })?;
            let renderer = Arc::new(Renderer::new(&h));
            scenes.insert(ep.scene_id.clone(), (Arc::new(h), renderer));
        }
        Ok(RolloutSource {
            episodes,
            scenes,
            fields: GeodesicCache::default(),
            agent,
        })
    }

    /// The episodes, in the given order.
    pub fn episodes(&self) -> &[Episode] {
        &self.episodes
    }

    /// Episode `index` and its scene's house and renderer.
    fn scene(&self, index: usize) -> Result<(&Episode, &Scene)> {
        let ep = self.episodes.get(index).ok_or_else(|| ModelError::Data {
            episode_id: String::new(),
            problem: format!(
                "episode index {index} out of range 0..{}",
                self.episodes.len()
            ),
        })?;
        let scene = self
            .scenes
            .get(&ep.scene_id)
            .ok_or_else(|| ModelError::Data {
                episode_id: ep.episode_id.0.clone(),
                problem: "scene not prepared".into(),
            })?;
        Ok((ep, scene))
    }

    /// The renderer of episode `index`'s scene (no task is built: for re-rendering poses).
    pub fn renderer(&self, index: usize) -> Result<Arc<Renderer>> {
        Ok(self.scene(index)?.1 .1.clone())
    }

    /// The house of episode `index`'s scene (for the privileged training targets).
    pub fn house(&self, index: usize) -> Result<Arc<House>> {
        Ok(self.scene(index)?.1 .0.clone())
    }

    /// The validated task of episode `index` and its scene's renderer.
    pub fn task(&self, index: usize) -> Result<(NavTask, Arc<Renderer>)> {
        let (ep, (house, renderer)) = self.scene(index)?;
        let task =
            NavTask::new(ep, house.clone(), self.agent, Some(&self.fields)).map_err(|e| {
                ModelError::Data {
                    episode_id: ep.episode_id.0.clone(),
                    problem: e.to_string(),
                }
            })?;
        Ok((task, renderer.clone()))
    }
}

/// [`rollout`] of each episode index in `indices`, in parallel (rayon), results in the
/// order of `indices`; `progress(done)` is called from worker threads as episodes finish.
/// Deterministic: each episode's randomness depends only on `(seed, index)`.
pub fn rollouts(
    source: &RolloutSource,
    indices: &[usize],
    cfg: &TrajectoryConfig,
    seed: u64,
    policy: Option<&dyn RolloutPolicy>,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Vec<Trajectory>> {
    let done = std::sync::atomic::AtomicUsize::new(0);
    indices
        .par_iter()
        .map(|&i| {
            let (mut task, renderer) = source.task(i)?;
            let t = rollout(&mut task, &renderer, cfg, i, seed, policy)?;
            progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
            Ok(t)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn macro_texts() {
        assert_eq!(macro_text(&[Action::Stop]), "stop");
        assert_eq!(macro_text(&[Action::MoveForward; 3]), "move forward 75 cm");
        assert_eq!(macro_text(&[Action::TurnLeft; 2]), "turn left 30 degrees");
        assert_eq!(macro_text(&[Action::TurnRight]), "turn right 15 degrees");
    }

    #[test]
    fn random_macros_are_non_stop_and_cover_all_nine() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut seen = std::collections::BTreeSet::new();
        for _ in 0..500 {
            let m = random_macro(&mut rng);
            assert!(!m.contains(&Action::Stop));
            seen.insert(macro_text(&m));
        }
        assert_eq!(seen.len(), 9);
    }
}
