//! What scoring does with an episode that has no trajectory: the policy a scoring run is
//! configured with and its report records.

use serde::{Deserialize, Serialize};

/// What to do with episodes that have no trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MissingPolicy {
    /// Score them as an agent that stayed at the reset position without STOP; list them.
    #[default]
    Reset,
    /// Fail with [`crate::EvalError::MissingTrajectories`].
    Error,
}

impl MissingPolicy {
    /// Name as written in reports.
    pub fn name(self) -> &'static str {
        match self {
            MissingPolicy::Reset => "reset",
            MissingPolicy::Error => "error",
        }
    }
}
