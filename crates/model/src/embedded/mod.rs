//! The embedded vision-language-action model: a small candle transformer that reads the
//! instruction, its own RGB frames and its own reasoning texts, and writes NaVILA-style
//! action text or reasoning text in a mode.
//!
//! - [`oracle`]: reasoning texts built from simulator ground truth (training targets only);
//! - [`trajectory`]: expert rollouts with DAgger-style perturbations, labelled by the oracle.

pub mod oracle;
pub mod trajectory;
