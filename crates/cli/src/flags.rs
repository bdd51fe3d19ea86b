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

/// The "(rerun with --resume to continue)" of a failed resumable run, said only where it
/// helps: the run's state file exists, and either this call started the run or it made
/// progress before failing (a resume refused at its start, say for another config, gets no
/// hint: rerunning it would be refused again).
pub fn resume_hint(state: &std::path::Path, resumed: bool, progressed: bool) -> &'static str {
    if state.is_file() && (!resumed || progressed) {
        adanav_run::RESUME_HINT
    } else {
        ""
    }
}

#[cfg(test)]
mod tests {
    use super::resume_hint;

    #[test]
    fn the_resume_hint_is_given_only_where_resuming_continues_the_run() {
        let dir = tempfile::tempdir().unwrap();
        let state = dir.path().join("state.json");
        // No state written: nothing to resume.
        assert_eq!(resume_hint(&state, false, false), "");
        std::fs::write(&state, "{}").unwrap();
        // A run this call started, failing before or after progress.
        assert!(resume_hint(&state, false, false).contains("--resume"));
        assert!(resume_hint(&state, false, true).contains("--resume"));
        // A resume that failed at once (refused): no hint; one that made progress: a hint.
        assert_eq!(resume_hint(&state, true, false), "");
        assert!(resume_hint(&state, true, true).contains("--resume"));
    }
}
