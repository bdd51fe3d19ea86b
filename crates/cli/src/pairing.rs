//! The pairing of checkpoint, reasoning modes and decoding that `eval`, `demo`, `ablate`,
//! `train` and `bench-model` use unless told otherwise.
//!
//! The default is the best the embedded model has measured (BENCHMARKS.md, first 1,000
//! val_unseen episodes): `models/vla-phase10` reasoning in the summary mode with
//! instruction-span decoding (+3.1 SR points at every step against no reasoning, where
//! description or error correction alone add nothing or hurt). `--pairing vla-base` is the
//! earlier pairing: the three-phase `models/vla-base`, all three modes, free decoding.
//! Explicit `--checkpoint`, `--modes` or `--[no-]instruction-spans` override either.

use adanav::ModeSetKind;
use adanav_eval::ReasoningMode;
use clap::ValueEnum;

/// The default checkpoint (relative to the repository root; compiled into the binary).
pub const DEFAULT_CHECKPOINT: &str = "models/vla-phase10";
/// The checkpoint of the earlier pairing (also compiled into the binary).
pub const VLA_BASE_CHECKPOINT: &str = "models/vla-base";

/// A checkpoint, its reasoning modes and its decoding.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ValueEnum)]
pub enum Pairing {
    /// models/vla-phase10, summary only, instruction-span decoding (the best measured).
    #[default]
    Default,
    /// models/vla-base, all three modes, free decoding (the earlier default).
    VlaBase,
}

impl Pairing {
    /// Its checkpoint directory.
    pub fn checkpoint(self) -> &'static str {
        match self {
            Pairing::Default => DEFAULT_CHECKPOINT,
            Pairing::VlaBase => VLA_BASE_CHECKPOINT,
        }
    }

    /// Its reasoning modes.
    pub fn modes(self) -> ModeSetKind {
        match self {
            Pairing::Default => ModeSetKind::Single(ReasoningMode::Summary),
            Pairing::VlaBase => ModeSetKind::All,
        }
    }

    /// Whether reasoning clauses are decoded as instruction spans.
    pub fn instruction_spans(self) -> bool {
        match self {
            Pairing::Default => true,
            Pairing::VlaBase => false,
        }
    }
}

/// The instruction-span setting from a pairing and the two explicit flags.
pub fn spans(pairing: Pairing, on: bool, off: bool) -> bool {
    if off {
        false
    } else {
        on || pairing.instruction_spans()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_override_the_pairing() {
        assert!(spans(Pairing::Default, false, false));
        assert!(!spans(Pairing::Default, false, true));
        assert!(!spans(Pairing::VlaBase, false, false));
        assert!(spans(Pairing::VlaBase, true, false));
        assert_eq!(Pairing::default().checkpoint(), DEFAULT_CHECKPOINT);
        assert_eq!(Pairing::VlaBase.modes(), ModeSetKind::All);
    }
}
