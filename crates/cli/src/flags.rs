//! The flag types and values several commands share (`eval`, `serve`, `train`, the study):
//! a leaf module, so that commands and the study import it and nothing imports back.

use adanav::ModeSetKind;
use adanav_eval::ReasoningMode;
use adanav_run::oracle_reasoning::ReasoningText;
use clap::ValueEnum;

/// Enabled reasoning modes.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ModesArg {
    /// Description, summary and error correction.
    All,
    /// Description only.
    Description,
    /// Summary only.
    Summary,
    /// Error correction only.
    ErrorCorrection,
    /// The generic control prompt only.
    Generic,
}

/// The modes of `--modes`.
pub fn modes_kind(m: ModesArg) -> ModeSetKind {
    match m {
        ModesArg::All => ModeSetKind::All,
        ModesArg::Description => ModeSetKind::Single(ReasoningMode::Description),
        ModesArg::Summary => ModeSetKind::Single(ReasoningMode::Summary),
        ModesArg::ErrorCorrection => ModeSetKind::Single(ReasoningMode::ErrorCorrection),
        ModesArg::Generic => ModeSetKind::Generic,
    }
}

/// The prior's units with `--reasoning prior --calibration`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PriorUnitsArg {
    /// delta 1 and sigma 0.75 calibrated spreads (the default).
    Spread,
    /// delta 0.2 and sigma 0.15 nats (the paper's literal values).
    Nats,
}

/// The file of a budget search in an output directory.
pub const BUDGET_FILE: &str = "budget.json";

/// `--reasoning-text`: model, oracle or oracle:Q.
pub fn parse_reasoning_text(s: &str) -> Result<ReasoningText, String> {
    s.parse()
}
