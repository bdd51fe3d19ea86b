//! The embedded vision-language-action model: a small candle transformer that reads the
//! instruction, its own RGB frames and its own reasoning texts, and writes NaVILA-style
//! action text or reasoning text in a mode.
//!
//! Data flow: [`trajectory`] rolls out the shortest-path expert with DAgger-style
//! perturbations (random macros, or a trained checkpoint's own macros) and labels every decision with the expert's action text and the
//! [`oracle`]'s reasoning texts; pretraining teaches [`vla::Vla`] (encoder [`vision`],
//! decoder [`transformer`], words from [`tokenizer`]) to write them; at inference the
//! model sees only its RGB frames and its own generated texts.
//!
//! The model is an [`adanav::NavModel`] ([`EmbeddedModel`]) over the observation type of
//! `adanav-model` ([`adanav_model::RgbFrame`]) and returns that crate's errors; the
//! evaluation runner that drives it is `adanav-run`.
#![deny(missing_docs)]

pub mod attention;
pub mod calls;
pub mod checkpoint;
pub mod config;
pub(crate) mod decode;
pub mod engine;
pub mod gemm;
pub mod model;
pub mod ops;
pub mod oracle;
pub mod policy;
pub mod pretrain;
pub mod prompt;
pub mod self_taught;
pub(crate) mod slot_state;
pub mod slots;
pub mod span;
pub mod tokenizer;
pub mod train_decoder;
pub mod trajectory;
pub mod transformer;
pub mod vision;
pub mod vla;

pub use calls::{CallStats, CallTotals};
pub use checkpoint::{load_checkpoint, save_checkpoint, LoadedVla};
pub use config::VlaConfig;
pub use decode::GenerationConfig;
pub use model::{EmbeddedModel, REASONER_DIR};
pub use policy::EmbeddedPolicy;
pub use slots::{configure_inference_threads, slot_threads};
pub use tokenizer::VlaTokenizer;
pub use vla::Vla;
