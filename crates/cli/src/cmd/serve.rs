//! `adanav serve`: the navigation server robots share (adanav_serve): the native session
//! API, StreamVLN's `/eval_vln`, a WebSocket per robot, `/healthz` and `/metrics`. The
//! model and the trigger come from the same flags, and the same construction, as
//! `adanav eval`'s.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context};

use adanav::Agent;
use adanav_model::{OpenAiModel, ParserConfig, SimEnvConfig};
use adanav_run::AgentSpec;
use adanav_serve::protocol::SimSettings;
use adanav_serve::{EngineConfig, ServeConfig};
use adanav_vla::GenerationConfig;

use super::eval::{ModelArg, TriggerFlags};
use super::openai_args::{sim_config, OpenAiArgs};
use crate::pairing::ModelChoice;

/// The `--model openai` flags of `adanav eval`, except that the backend's key is
/// `--backend-api-key-env` (`--api-key-env` is the server's own token here).
#[derive(clap::Args, Debug, Clone)]
pub struct BackendFlags {
    /// Server base URL ending in /v1 (repeat for round-robin over several servers).
    #[arg(long = "base-url")]
    pub base_url: Vec<String>,
    /// Served model name.
    #[arg(long = "model-name")]
    pub model_name: Option<String>,
    /// Environment variable holding the VLM server's API key.
    #[arg(long = "backend-api-key-env")]
    pub backend_api_key_env: Option<String>,
    /// Backend config (TOML; defaults: configs/openai.toml): timeouts, retries, backoff.
    #[arg(long = "openai-config")]
    pub openai_config: Option<PathBuf>,
    /// top_logprobs per action token (overrides the config).
    #[arg(long = "top-logprobs", allow_hyphen_values = true)]
    pub top_logprobs: Option<i32>,
}

impl BackendFlags {
    fn args(&self) -> OpenAiArgs {
        OpenAiArgs {
            base_url: self.base_url.clone(),
            model_name: self.model_name.clone(),
            api_key_env: self.backend_api_key_env.clone(),
            openai_config: self.openai_config.clone(),
            top_logprobs: self.top_logprobs,
        }
    }
}

/// The model and trigger flags (those of `adanav eval`).
#[derive(clap::Args, Debug, Clone)]
pub struct ModelFlags {
    /// Base model.
    #[arg(long, value_enum, default_value = "embedded")]
    pub model: ModelArg,
    #[command(flatten)]
    pub openai: BackendFlags,
    #[command(flatten)]
    pub choice: ModelChoice,
    #[command(flatten)]
    pub trigger: TriggerFlags,
    /// Root seed (with each session's episode id it seeds the session, as in eval).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// A loaded base model.
pub enum Loaded {
    /// The embedded VLA.
    Embedded(Box<adanav_vla::EmbeddedModel>),
    /// An OpenAI-compatible server.
    OpenAi(Box<OpenAiModel>),
}

impl ModelFlags {
    /// The model, the agent and the simulator settings the model expects.
    pub fn load(&self) -> anyhow::Result<(Loaded, Agent, SimEnvConfig)> {
        let embedded = matches!(self.model, ModelArg::Embedded);
        let (reasoning, policy, modes) = self.trigger.resolve(self.choice.modes(embedded))?;
        let (model, sim, fallback, dims) = match self.model {
            ModelArg::Embedded => {
                let mut m = crate::default_model::load(&self.choice.checkpoint())?;
                m.set_generation(GenerationConfig {
                    instruction_spans: self.choice.instruction_spans(),
                    ..GenerationConfig::default()
                });
                let sim = m.sim_config();
                let dims = adanav::NavModel::feature_dims(&m);
                (
                    Loaded::Embedded(Box::new(m)),
                    sim,
                    ParserConfig::default().fallback.action(),
                    dims,
                )
            }
            ModelArg::Openai => {
                self.choice.check_served()?;
                let cfg = self.openai.args().resolve()?;
                let sim = sim_config(&cfg);
                let fallback = cfg.parser.fallback.action();
                let m =
                    OpenAiModel::new(cfg).context("setting up the OpenAI-compatible backend")?;
                let dims = adanav::NavModel::feature_dims(&m);
                (Loaded::OpenAi(Box::new(m)), sim, fallback, dims)
            }
        };
        let agent = AgentSpec {
            reasoning,
            modes,
            policy,
            sim,
            parse_fallback: fallback,
            seed: self.seed,
        }
        .build(dims)
        .context("building the trigger")?;
        Ok((model, agent, sim))
    }
}

/// Server flags beside the model's.
#[derive(clap::Args, Debug, Clone)]
pub struct ServerFlags {
    /// Address to listen on: loopback by default; e.g. 0.0.0.0:8080 to expose it.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// Environment variable holding a bearer token that every request but /healthz must
    /// send (`Authorization: Bearer <token>`).
    #[arg(long)]
    pub api_key_env: Option<String>,
    /// Largest request body, bytes.
    #[arg(long, default_value_t = adanav_serve::server::DEFAULT_MAX_BODY)]
    pub max_body_bytes: usize,
    /// Sessions held at once.
    #[arg(long, default_value_t = 256)]
    pub max_sessions: usize,
    /// Seconds after which an idle session is dropped.
    #[arg(long, default_value_t = 300.0)]
    pub idle_timeout_s: f64,
    /// Milliseconds a batched round waits for the other sessions' frames.
    #[arg(long, default_value_t = 5.0)]
    pub batch_wait_ms: f64,
}

impl ServerFlags {
    /// The server's config for a model expecting `sim`.
    pub fn config(&self, sim: SimEnvConfig, trigger: String) -> anyhow::Result<ServeConfig> {
        let api_key = match &self.api_key_env {
            None => None,
            Some(var) => {
                let v = std::env::var(var).with_context(|| {
                    format!("--api-key-env: environment variable `{var}` is not set")
                })?;
                if v.is_empty() {
                    bail!("--api-key-env: environment variable `{var}` is empty");
                }
                Some(v)
            }
        };
        if !(self.idle_timeout_s > 0.0 && self.idle_timeout_s.is_finite()) {
            bail!("--idle-timeout-s must be positive");
        }
        if !(self.batch_wait_ms >= 0.0 && self.batch_wait_ms.is_finite()) {
            bail!("--batch-wait-ms must be >= 0");
        }
        Ok(ServeConfig {
            listen: self.listen,
            api_key,
            max_body_bytes: self.max_body_bytes,
            engine: EngineConfig {
                max_sessions: self.max_sessions,
                idle_timeout: Duration::from_secs_f64(self.idle_timeout_s),
                batch_wait: Duration::from_secs_f64(self.batch_wait_ms / 1e3),
                frame_width: sim.camera.width,
                frame_height: sim.camera.height,
            },
            sim: SimSettings {
                agent: sim.agent,
                camera: sim.camera,
            },
            trigger,
        })
    }
}

/// Arguments of `adanav serve`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    pub model: ModelFlags,
    #[command(flatten)]
    pub server: ServerFlags,
}

/// A tokio runtime for the server's I/O (the model runs on its own thread).
pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// Starts a server for the loaded model on `rt` (ends on `signal`).
pub fn start(
    rt: &tokio::runtime::Runtime,
    model: Loaded,
    agent: Agent,
    cfg: ServeConfig,
    signal: impl std::future::Future<Output = ()> + Send + 'static,
) -> anyhow::Result<adanav_serve::Server> {
    let listen = cfg.listen;
    let server = rt.block_on(async move {
        match model {
            Loaded::Embedded(m) => adanav_serve::start(*m, agent, cfg, signal).await,
            Loaded::OpenAi(m) => adanav_serve::start(*m, agent, cfg, signal).await,
        }
    });
    server.with_context(|| format!("starting the server on {listen}"))
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let (model, agent, sim) = args.model.load()?;
    let trigger = format!("{:?}", agent.trigger);
    let cfg = args.server.config(sim, trigger)?;
    let rt = runtime()?;
    let server = start(
        &rt,
        model,
        agent,
        cfg,
        adanav_serve::server::shutdown_signal(),
    )?;
    eprintln!(
        "adanav serve: listening on http://{} (POST /v1/sessions, /eval_vln, GET /v1/ws, /healthz, /metrics); Ctrl-C stops after the steps in flight",
        server.addr
    );
    rt.block_on(server.wait()).context("serving")?;
    eprintln!("adanav serve: stopped");
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    #[derive(Parser)]
    struct Flags {
        #[command(flatten)]
        server: super::ServerFlags,
        #[command(flatten)]
        model: super::ModelFlags,
    }

    #[test]
    fn the_server_binds_loopback_unless_told_otherwise() {
        let f = Flags::parse_from(["serve"]);
        assert!(f.server.listen.ip().is_loopback(), "{}", f.server.listen);
        assert!(f.server.api_key_env.is_none());
        let f = Flags::parse_from([
            "serve",
            "--listen",
            "0.0.0.0:9000",
            "--api-key-env",
            "TOKEN",
            "--backend-api-key-env",
            "VLM_KEY",
        ]);
        assert_eq!(f.server.listen.port(), 9000);
        assert_eq!(f.server.api_key_env.as_deref(), Some("TOKEN"));
        assert_eq!(
            f.model.openai.args().api_key_env.as_deref(),
            Some("VLM_KEY")
        );
    }
}
