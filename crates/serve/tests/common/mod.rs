//! Shared test helpers: the committed checkpoint, a small generated dataset, and a server
//! on 127.0.0.1:0 on its own tokio runtime.
#![allow(dead_code)]

use std::path::PathBuf;
use std::time::Duration;

use adanav::Agent;
use adanav::NavModel;
use adanav_model::{ParserConfig, RgbFrame, SimEnvConfig};
use adanav_run::{AgentSpec, Reasoning};
use adanav_serve::protocol::SimSettings;
use adanav_serve::{EngineConfig, ServeConfig, Server};
use adanav_vla::EmbeddedModel;

/// The committed default checkpoint.
pub fn model() -> EmbeddedModel {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/vla-base");
    EmbeddedModel::from_checkpoint(&dir).unwrap()
}

/// `n` val_unseen episodes in one house; the directory and the episodes file.
pub fn dataset(n: usize) -> (tempfile::TempDir, PathBuf) {
    use adanav_sim::dataset::{generate_dataset, DatasetConfig};
    let data = tempfile::tempdir().unwrap();
    let cfg = DatasetConfig {
        train_episodes: 0,
        val_seen_episodes: 0,
        val_unseen_episodes: n,
        train_houses: 0,
        val_unseen_houses: 1,
        ..DatasetConfig::default()
    };
    generate_dataset(&cfg, data.path(), &|_| {}).unwrap();
    let p = data.path().join("r2r/val_unseen/val_unseen.json.gz");
    (data, p)
}

/// The agent `adanav eval --reasoning <reasoning>` builds for `model`.
pub fn parts(model: &impl NavModel, sim: SimEnvConfig, reasoning: Reasoning) -> Agent {
    AgentSpec {
        reasoning,
        modes: adanav::ModeSetKind::All,
        policy: None,
        sim,
        parse_fallback: ParserConfig::default().fallback.action(),
        seed: 7,
    }
    .build(model.feature_dims())
    .unwrap()
}

/// Server settings for tests.
pub fn config(sim: SimEnvConfig) -> ServeConfig {
    ServeConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        api_key: None,
        max_body_bytes: 1 << 20,
        engine: EngineConfig {
            max_sessions: 64,
            idle_timeout: Duration::from_secs(60),
            batch_wait: Duration::from_millis(5),
            frame_width: sim.camera.width,
            frame_height: sim.camera.height,
        },
        sim: SimSettings {
            agent: sim.agent,
            camera: sim.camera,
        },
        trigger: "test".into(),
    }
}

/// A running server and the runtime it runs on.
pub struct Running {
    pub rt: tokio::runtime::Runtime,
    pub server: Option<Server>,
    pub url: String,
}

impl Running {
    pub fn start<M: NavModel<Obs = RgbFrame> + Send + 'static>(
        model: M,
        agent: Agent,
        cfg: ServeConfig,
    ) -> Running {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        let server = rt
            .block_on(adanav_serve::start(
                model,
                agent,
                cfg,
                std::future::pending(),
            ))
            .unwrap();
        let url = format!("http://{}", server.addr);
        Running {
            rt,
            server: Some(server),
            url,
        }
    }

    pub fn client(&self) -> adanav_serve::client::NavClient {
        adanav_serve::client::NavClient::new(&self.url, None, Duration::from_secs(60))
    }

    pub fn shutdown(&mut self) {
        if let Some(s) = self.server.take() {
            self.rt.block_on(s.shutdown()).unwrap();
        }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// A frame of the model's size with a pattern.
pub fn frame(w: u32, h: u32, seed: u32) -> RgbFrame {
    RgbFrame {
        width: w,
        height: h,
        rgb: (0..w * h * 3)
            .map(|i| ((i.wrapping_mul(31) ^ seed.wrapping_mul(97)) % 251) as u8)
            .collect(),
    }
}
