//! AdaNav on robots. A navigation server many robots share ([`server`]: HTTP, the
//! StreamVLN-compatible `/eval_vln`, WebSockets; [`engine`]: the model thread that batches
//! every session's frames through the model's slots with the same per-episode agent state
//! as `adanav eval`), the HTTP client robots use ([`client`]), the simulated robot that
//! drives simulator episodes over HTTP ([`sim_robot`]), and a rosbridge v2 client for a
//! real robot ([`rosbridge`], [`robot`]).

#![deny(missing_docs)]

pub mod client;
pub mod engine;
pub mod error;
pub mod frame;
pub mod metrics;
pub mod protocol;
pub mod robot;
pub mod rosbridge;
pub mod server;
pub mod sim_robot;

pub use engine::EngineConfig;
pub use error::{ApiError, Result, ServeError};
pub use server::{start, ServeConfig, Server};
