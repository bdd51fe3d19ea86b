//! # adanav: uncertainty-adaptive reasoning for VLN-CE
//!
//! The method of AdaNav (Ding et al., 2025), generic over the base model ([`NavModel`]) and
//! the environment ([`NavEnv`]):
//!
//! - [`entropy`]: action entropy H_t (Eq. 5), exact or bracketed from top-k log-probs;
//! - [`history`]: the entropy history H_<=t and its feature vector;
//! - [`uar`]: the UAR block (Eq. 6-7), `pi_sel = softmax(W1 H + W2 o + W3 I + b)`;
//! - [`prior`] and [`calibrate`]: the uncertainty prior (Eq. 8) and its tau0;
//! - [`schedule`]: fusion `p_final = lambda p_prior + (1 - lambda) pi_sel` (Eq. 9);
//! - [`reward`]: progress, reasoning cost, returns and group advantages (Eq. 10-12);
//! - [`trigger`]: the trigger policies of the ablations;
//! - [`agent`]: the batched agent loop; [`train`]: Heuristic-to-RL (Algorithm 1).
//!
//! ```
//! use adanav::prior::prior_probs;
//! use adanav::PriorConfig;
//! // Mean entropy below tau0 (default 1.0): "no reasoning" is the most probable output;
//! // above it, the first mode.
//! let p = prior_probs(&PriorConfig::default(), 0.95, 4);
//! assert!(p[0] > p[1] && p[1] > p[2]);
//! let p = prior_probs(&PriorConfig::default(), 1.05, 4);
//! assert!(p[1] > p[0] && p[1] > p[2]);
//! ```
#![deny(missing_docs)]

pub mod adamw;
pub mod agent;
pub mod calibrate;
pub mod checkpoint;
pub mod config;
pub mod entropy;
pub mod env;
pub mod error;
pub mod history;
pub mod io;
pub mod mode;
pub mod model;
pub mod prior;
pub mod reward;
pub mod schedule;
pub mod train;
pub mod trigger;
pub mod uar;

pub use agent::{
    push_step, rollout_seed, Agent, AgentEpisode, Deciding, DecisionMark, DecisionSample,
    ModelCall, Rollout, Script, Scripts, StepDecision, StreamStats,
};
pub use calibrate::{calibrate_tau0, Calibration};
pub use config::{
    AgentConfig, BranchConfig, BranchLoss, CalibrationConfig, CalibrationStatistic, Continuation,
    CostReference, Credit, LengthBasis, NoSuccessRule, PriorConfig, PriorUnits, RewardConfig,
    ScheduleConfig, ScheduleKind, Selection, TrainConfig, TriggerConfig, TriggerKind, UarConfig,
};
pub use entropy::{action_entropy, ActionEntropy, EntropyBound, TokenDistributions};
pub use env::{EnvSource, NavEnv};
pub use error::{CoreError, Result};
pub use history::{EntropyHistory, HistoryConfig};
pub use mode::{ModeSet, ModeSetKind};
pub use model::{
    ActOutput, ActRequest, EpisodeStart, FeatureDims, NavModel, ReasonOutput, ReasonRequest,
};
pub use reward::{RewardStep, RolloutOutcome};
pub use train::{train, train_with, training_agent, IterationLog, TrainOptions, TrainOutcome};
pub use trigger::{decision_rng, Decision, Trigger, TriggerState};
pub use uar::{UarBlock, UarDims, UarInput};
