//! A checkpoint as DAgger's learner: the rollouts of pretraining execute its greedy macros
//! ([`crate::trajectory::RolloutPolicy`]), exactly as `adanav eval --reasoning none` runs it.

use adanav::{ActRequest, EpisodeStart, NavModel};
use adanav_model::error::{ModelError, Result};
use adanav_model::sim_env::RgbFrame;
use adanav_sim::Action;

use crate::model::EmbeddedModel;
use crate::trajectory::{PolicyEpisode, RolloutPolicy};

/// A checkpoint as DAgger's learner ([`RolloutPolicy`]): greedy, without reasoning, reading
/// frames at the checkpoint's camera, exactly as `adanav eval --reasoning none` runs it.
/// Episodes roll out in parallel; each takes a model from a pool (loading another copy when
/// the pool is empty, so at most one per worker thread) and puts it back when it ends.
#[derive(Debug)]
pub struct EmbeddedPolicy {
    dir: std::path::PathBuf,
    camera: adanav_sim::render::Camera,
    pool: std::sync::Mutex<Vec<EmbeddedModel>>,
}

impl EmbeddedPolicy {
    /// Loads the checkpoint directory `dir` (errors name it).
    pub fn load(dir: &std::path::Path) -> Result<EmbeddedPolicy> {
        let model = EmbeddedModel::from_checkpoint(dir)?;
        Ok(EmbeddedPolicy {
            dir: dir.to_path_buf(),
            camera: model.sim_config().camera,
            pool: std::sync::Mutex::new(vec![model]),
        })
    }

    fn take(&self) -> Result<EmbeddedModel> {
        let pooled = self
            .pool
            .lock()
            .map_err(|_| ModelError::Tensor("learner pool lock poisoned".into()))?
            .pop();
        match pooled {
            Some(m) => Ok(m),
            None => EmbeddedModel::from_checkpoint(&self.dir),
        }
    }
}

/// One episode of an [`EmbeddedPolicy`]: slot 0 of a pooled model.
struct PolicyRun<'a> {
    policy: &'a EmbeddedPolicy,
    model: Option<EmbeddedModel>,
    episode_id: String,
}

impl PolicyRun<'_> {
    fn model(&mut self) -> Result<&mut EmbeddedModel> {
        self.model
            .as_mut()
            .ok_or_else(|| ModelError::Tensor("learner used after its episode ended".into()))
    }

    fn err(&self, e: adanav::CoreError) -> ModelError {
        ModelError::Data {
            episode_id: self.episode_id.clone(),
            problem: format!("learner: {e}"),
        }
    }
}

impl Drop for PolicyRun<'_> {
    fn drop(&mut self) {
        if let Some(mut m) = self.model.take() {
            // Ending a slot only drops cached tensors; a poisoned pool just loses the copy.
            let _ = m.end(&[0]);
            if let Ok(mut pool) = self.policy.pool.lock() {
                pool.push(m);
            }
        }
    }
}

impl PolicyEpisode for PolicyRun<'_> {
    fn observe(&mut self, frame: &RgbFrame) -> Result<()> {
        let r = self.model()?.observe(0, frame);
        r.map_err(|e| self.err(e))
    }

    fn decide(&mut self, frame: &RgbFrame) -> Result<Vec<Action>> {
        let r = self.model()?.act(&[ActRequest {
            slot: 0,
            obs: frame,
        }]);
        let mut out = r.map_err(|e| self.err(e))?;
        Ok(out.pop().map(|o| o.actions).unwrap_or_default())
    }
}

impl RolloutPolicy for EmbeddedPolicy {
    fn camera(&self) -> adanav_sim::render::Camera {
        self.camera
    }

    fn start(
        &self,
        episode_id: &str,
        instruction: &str,
        seed: u64,
    ) -> Result<Box<dyn PolicyEpisode + '_>> {
        let mut model = self.take()?;
        let begun = model.begin_all(&[EpisodeStart {
            episode_id: episode_id.to_string(),
            instruction: instruction.to_string(),
            seed,
        }]);
        let run = PolicyRun {
            policy: self,
            model: Some(model),
            episode_id: episode_id.to_string(),
        };
        begun.map_err(|e| run.err(e))?;
        Ok(Box::new(run))
    }
}
