//! A VLN-CE navigation task: one episode in its house, with the env at the start pose and the
//! goal's geodesic field, validated so that the episode can actually be run (habitat-lab's
//! `VLNCEDatasetV1` episodes + `NavigationTask.reset`).
//!
//! Checks, each an error naming the episode: finite positions, the scene matches the house,
//! the start is navigable (not inside a wall or furniture), every goal is reachable from the
//! start. Distances are the minimum over goals, as VLN-CE's `DistanceToGoal` does.

use std::sync::Arc;

use crate::collision::Collider;
use crate::config::AgentConfig;
use crate::env::Env;
use crate::episode::Episode;
use crate::error::{Result, SimError};
use crate::follower::ShortestPathFollower;
use crate::geodesic::{GeodesicCache, GeodesicField};
use crate::house::House;
use crate::pose::Pose;
use crate::scene::SceneCache;

/// An episode ready to run.
#[derive(Debug, Clone)]
pub struct NavTask {
    /// The episode.
    pub episode: Episode,
    /// The house.
    pub house: Arc<House>,
    /// The environment, at the start pose after [`NavTask::new`] / [`NavTask::reset`].
    pub env: Env,
    /// One geodesic field per goal (same order as `episode.goals`).
    pub fields: Vec<Arc<GeodesicField>>,
    start: Pose,
    start_distance: f64,
}

impl NavTask {
    /// Build and validate the task of `episode` in `house`. With a `cache`, goal fields are
    /// shared across tasks.
    pub fn new(
        episode: &Episode,
        house: Arc<House>,
        cfg: AgentConfig,
        cache: Option<&GeodesicCache>,
    ) -> Result<NavTask> {
        let bad = |field: &'static str, problem: String| SimError::BadTask {
            episode_id: episode.episode_id.0.clone(),
            scene_id: episode.scene_id.clone(),
            field,
            problem,
        };
        if episode.scene_id != house.scene_id() {
            return Err(bad(
                "scene_id",
                format!("the house given is `{}`", house.scene_id()),
            ));
        }
        let finite = |p: &[f64; 3]| p.iter().all(|v| v.is_finite());
        if !finite(&episode.start_position) {
            return Err(bad(
                "start_position",
                format!("non-finite {:?}", episode.start_position),
            ));
        }
        if episode.goals.is_empty() {
            return Err(bad("goals", "no goal".into()));
        }
        if let Some(g) = episode.goals.iter().find(|g| !finite(&g.position)) {
            return Err(bad("goals", format!("non-finite goal {:?}", g.position)));
        }
        let start = Pose::from_quaternion(episode.start_position, episode.start_rotation);
        let collider = Arc::new(Collider::new(&house, cfg.radius));
        let env =
            Env::with_collider(house.clone(), collider.clone(), cfg, start).map_err(
                |e| match e {
                    SimError::NotNavigable { problem, .. } => bad(
                        "start_position",
                        format!("{:?} is not navigable: {problem}", episode.start_position),
                    ),
                    other => other,
                },
            )?;
        let mut fields = Vec::new();
        for g in &episode.goals {
            let f = match cache {
                Some(c) => c.get(&house, g.position, cfg.radius),
                None => Arc::new(GeodesicField::new(&house, g.position, cfg.radius)),
            };
            fields.push(f);
        }
        let start_distance = min_distance(&fields, episode.start_position);
        if !start_distance.is_finite() {
            let gp = episode.goals[0].position;
            let inside = !collider.is_free([gp[0], gp[2]]);
            return Err(bad(
                "goals",
                format!(
                    "goal {gp:?} cannot be reached from the start {:?}{}",
                    episode.start_position,
                    if inside {
                        " (the goal lies inside a wall or furniture, or outside the house)"
                    } else {
                        " (they are in disconnected parts of the house)"
                    }
                ),
            ));
        }
        Ok(NavTask {
            episode: episode.clone(),
            house,
            env,
            fields,
            start,
            start_distance,
        })
    }

    /// Build the task with the house of the episode's scene id from `scenes`
    /// ([`SimError::UnknownScene`] for MP3D ids).
    pub fn from_scenes(
        episode: &Episode,
        scenes: &SceneCache,
        cfg: AgentConfig,
        cache: Option<&GeodesicCache>,
    ) -> Result<NavTask> {
        let house = scenes.get(&episode.scene_id, &episode.episode_id.0)?;
        NavTask::new(episode, house, cfg, cache)
    }

    /// Put the agent back at the start pose with a fresh step count.
    pub fn reset(&mut self) -> Result<()> {
        self.env = Env::with_collider(
            self.house.clone(),
            self.env.collider().clone(),
            *self.env.config(),
            self.start,
        )?;
        Ok(())
    }

    /// The start pose.
    pub fn start(&self) -> Pose {
        self.start
    }

    /// Geodesic distance from the start to the nearest goal, metres (recomputed in the
    /// simulator, as VLN-CE's SPL does, not read from `info.geodesic_distance`).
    pub fn start_distance(&self) -> f64 {
        self.start_distance
    }

    /// Geodesic distance from the agent's current position to the nearest goal.
    pub fn distance_to_goal(&self) -> f64 {
        self.distance_from(self.env.pose().position)
    }

    /// Geodesic distance from `pos` to the nearest goal (`inf` when unreachable).
    pub fn distance_from(&self, pos: [f64; 3]) -> f64 {
        min_distance(&self.fields, pos)
    }

    /// The oracle expert toward the first goal (VLN-CE's expert uses the first goal),
    /// stopping within one forward step of it.
    pub fn follower(&self) -> ShortestPathFollower {
        self.follower_with_stop_radius(self.env.config().forward_step)
    }

    /// The oracle expert toward the first goal, stopping within `stop_radius` metres
    /// (geodesic) of it: a wider radius than one step labels STOP over a region instead of
    /// at one pose (VLN-CE's DAgger oracle uses 0.5 m).
    pub fn follower_with_stop_radius(&self, stop_radius: f64) -> ShortestPathFollower {
        let cfg = self.env.config();
        ShortestPathFollower::new(self.fields[0].clone(), cfg.turn_angle(), stop_radius)
    }
}

fn min_distance(fields: &[Arc<GeodesicField>], pos: [f64; 3]) -> f64 {
    fields
        .iter()
        .map(|f| f.distance(pos))
        .fold(f64::INFINITY, f64::min)
}
