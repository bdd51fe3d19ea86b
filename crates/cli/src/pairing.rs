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

/// The flags that choose the embedded checkpoint, its modes and its decoding, shared by
/// `eval`, `serve`, `robot` and `bench-serve`.
#[derive(clap::Args, Debug, Clone)]
pub struct ModelChoice {
    /// The checkpoint, modes and decoding used unless --checkpoint, --modes or
    /// --[no-]instruction-spans say otherwise: `default` (models/vla-phase10, summary,
    /// instruction spans: the best measured) or `vla-base` (the earlier default).
    #[arg(long, value_enum, default_value = "default")]
    pub pairing: Pairing,
    /// Embedded-model checkpoint directory (`adanav pretrain --out`; default: the pairing's).
    #[arg(long)]
    pub checkpoint: Option<std::path::PathBuf>,
    /// Enabled reasoning modes (default: the pairing's with --model embedded, all three
    /// with --model openai).
    #[arg(long, value_enum)]
    pub modes: Option<crate::flags::ModesArg>,
    /// Decode the clause a reasoning text names after "now :" as a verbatim span of the
    /// instruction, chosen by the model (embedded model only; see
    /// adanav_vla::span; on in the default pairing).
    #[arg(long, conflicts_with = "no_instruction_spans")]
    pub instruction_spans: bool,
    /// Free decoding of reasoning texts even where the pairing uses instruction spans.
    #[arg(long)]
    pub no_instruction_spans: bool,
}

impl ModelChoice {
    /// The embedded checkpoint: `--checkpoint`, else the pairing's.
    pub fn checkpoint(&self) -> std::path::PathBuf {
        self.checkpoint
            .clone()
            .unwrap_or_else(|| std::path::PathBuf::from(self.pairing.checkpoint()))
    }

    /// The modes: `--modes`, else the pairing's for the embedded model and all three for
    /// a served VLM.
    pub fn modes(&self, embedded: bool) -> ModeSetKind {
        match (self.modes, embedded) {
            (Some(m), _) => crate::flags::modes_kind(m),
            (None, true) => self.pairing.modes(),
            (None, false) => ModeSetKind::All,
        }
    }

    /// Whether reasoning clauses are decoded as instruction spans.
    pub fn instruction_spans(&self) -> bool {
        spans(
            self.pairing,
            self.instruction_spans,
            self.no_instruction_spans,
        )
    }

    /// An error for the embedded-only flags given with a served VLM.
    pub fn check_served(&self) -> anyhow::Result<()> {
        if self.checkpoint.is_some() {
            anyhow::bail!(
                "--checkpoint needs --model embedded (the OpenAI backend's model is the server's)"
            );
        }
        if self.instruction_spans {
            anyhow::bail!(
                "--instruction-spans needs --model embedded (it constrains the embedded model's decoding)"
            );
        }
        Ok(())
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
