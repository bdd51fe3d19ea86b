//! The wire format of the navigation server, shared by the server, the HTTP client of
//! `adanav sim-robot` / `adanav robot` and the tests: JSON bodies of the native API, the
//! StreamVLN-compatible endpoint and the WebSocket messages, and the JSON error body.
//!
//! Frames map to decisions one primitive at a time: the robot posts the frame it sees, the
//! reply names one primitive to execute; on a frame where the model decided, the reply also
//! carries the decision (action text, all its primitives, entropy, reasoning). The next
//! frames, while primitives of that action text are queued, only enter the model's frame
//! history and are answered with the next queued primitive, exactly as `adanav eval` feeds
//! its env steps (docs/ARCHITECTURE.md, "serve").

use adanav::ModelCall;
use adanav_eval::ReasoningMode;
use adanav_sim::Action;
use serde::{Deserialize, Serialize};

/// `POST /v1/sessions` (and the WebSocket's first message).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreateSession {
    /// The navigation instruction.
    pub instruction: String,
    /// Optional settings.
    #[serde(default)]
    pub settings: SessionSettings,
}

/// Optional per-session settings.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SessionSettings {
    /// Episode id: with `rollout_index` and the server's root seed it seeds the session's
    /// randomness (`adanav::rollout_seed`), so a session replays an `adanav eval` episode
    /// given the same id (default: the session id).
    pub episode_id: Option<String>,
    /// Rollout index (default 0, as `adanav eval`).
    pub rollout_index: u64,
    /// Step budget of the session, at most the server's (default: the server's).
    pub max_steps: Option<u32>,
}

/// Reply of `POST /v1/sessions`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionCreated {
    /// The session id (unguessable; use it in the step URL).
    pub session_id: String,
    /// The episode id seeding the session.
    pub episode_id: String,
    /// The session's step budget.
    pub max_steps: u32,
    /// The model's input size: frames of any other size are resized to it.
    pub frame_width: u32,
    /// See `frame_width`.
    pub frame_height: u32,
}

/// Reply of `GET /v1/sessions/{id}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionState {
    /// The session id.
    pub session_id: String,
    /// The episode id.
    pub episode_id: String,
    /// The instruction.
    pub instruction: String,
    /// Primitives executed (STOP included).
    pub steps: u32,
    /// Model decisions.
    pub decisions: u32,
    /// Primitives of the last action text still queued.
    pub queued: usize,
    /// The action entropy of each decision, in order (the entropy history).
    pub entropies: Vec<f64>,
    /// Reasoning calls by mode.
    pub reasoning_calls: std::collections::BTreeMap<ReasoningMode, u32>,
    /// The latest reasoning text (the reasoning memory's newest entry), if any.
    pub last_reasoning: Option<String>,
    /// `null` while running; `"stop"` or `"max_steps"` once finished, `"failed"` after a
    /// backend failure.
    pub finished: Option<String>,
    /// Seconds since the last request of the session.
    pub idle_s: f64,
}

/// The reasoning of a decision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reasoning {
    /// The mode.
    pub mode: ReasoningMode,
    /// The text (kept in the session's reasoning memory).
    pub text: String,
    /// Tokens of the text.
    pub tokens: u32,
}

/// Reply of a step (`POST /v1/sessions/{id}/step`, a WebSocket frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepReply {
    /// Index of this primitive in the session (0 = the first).
    pub step: u32,
    /// The primitive to execute now: 0 STOP, 1 forward, 2 left, 3 right (docs/CONVENTIONS.md).
    pub action: u8,
    /// Whether the model decided on this frame (else the primitive was queued by an earlier
    /// decision and the decision fields are empty).
    pub decision: bool,
    /// The decision's action text.
    pub action_text: Option<String>,
    /// The decision's primitives in execution order (the first is `action`); empty when
    /// `decision` is false.
    pub primitives: Vec<u8>,
    /// Action entropy of the draft, nats (the value the trigger decided on).
    pub entropy: Option<f64>,
    /// Whether `entropy` is exact (full distributions) or a top-k bracket's point value.
    pub entropy_exact: Option<bool>,
    /// Upper end of the bracket of an inexact entropy.
    pub entropy_upper: Option<f64>,
    /// Largest per-token missing mass of an inexact entropy.
    pub missing_mass: Option<f64>,
    /// The reasoning of the decision, or `null` when it did not reason.
    pub reasoning: Option<Reasoning>,
    /// Tokens of the decision's action calls.
    pub action_tokens: u32,
    /// Whether the action text parsed to nothing and the fallback primitive was taken.
    pub fallback: bool,
    /// Model time of the decision, milliseconds.
    pub model_ms: f64,
    /// Whether `action` is STOP.
    pub stop: bool,
    /// Whether the session ended with this primitive (STOP, or the step budget).
    pub done: bool,
    /// Server time of the request (decode, queueing, model), milliseconds.
    pub latency_ms: f64,
}

impl StepReply {
    /// The reply of executing `action` at `step`, with `call` when the model decided now.
    pub fn new(step: u32, action: Action, call: Option<&ModelCall>, done: bool) -> StepReply {
        StepReply {
            step,
            action: action.id(),
            decision: call.is_some(),
            action_text: call.map(|c| c.action_text.clone()),
            primitives: call
                .map_or_else(Vec::new, |c| c.primitives.iter().map(|a| a.id()).collect()),
            entropy: call.map(|c| c.entropy.value),
            entropy_exact: call.map(|c| c.entropy.exact),
            entropy_upper: call.filter(|c| !c.entropy.exact).map(|c| c.entropy.upper),
            missing_mass: call
                .filter(|c| !c.entropy.exact)
                .map(|c| c.entropy.max_missing_mass),
            reasoning: call.and_then(|c| {
                Some(Reasoning {
                    mode: c.mode?,
                    text: c.reasoning_text.clone().unwrap_or_default(),
                    tokens: c.reasoning_tokens,
                })
            }),
            action_tokens: call.map_or(0, |c| c.action_tokens),
            fallback: call.is_some_and(|c| c.fallback),
            model_ms: call.map_or(0.0, |c| c.model_ms),
            stop: action == Action::Stop,
            done,
            latency_ms: 0.0,
        }
    }

    /// The primitive to execute.
    pub fn primitive(&self) -> Option<Action> {
        Action::from_id(self.action)
    }

    /// The decision as the agent loop recorded it (for a robot that writes the same
    /// episode records as `adanav eval`, [`adanav::push_step`]); `None` when the model did
    /// not decide on this frame.
    pub fn model_call(&self) -> Option<ModelCall> {
        if !self.decision {
            return None;
        }
        let value = self.entropy.unwrap_or(f64::NAN);
        let exact = self.entropy_exact.unwrap_or(true);
        Some(ModelCall {
            entropy: adanav::ActionEntropy {
                value,
                lower: value,
                upper: self.entropy_upper.unwrap_or(value),
                max_missing_mass: self.missing_mass.unwrap_or(0.0),
                exact,
                flagged: false,
            },
            mode: self.reasoning.as_ref().map(|r| r.mode),
            reasoning_tokens: self.reasoning.as_ref().map_or(0, |r| r.tokens),
            reasoning_text: self.reasoning.as_ref().map(|r| r.text.clone()),
            action_tokens: self.action_tokens,
            action_text: self.action_text.clone().unwrap_or_default(),
            primitives: self
                .primitives
                .iter()
                .filter_map(|&a| Action::from_id(a))
                .collect(),
            fallback: self.fallback,
            model_ms: self.model_ms,
        })
    }
}

/// The `json` part of StreamVLN's `POST /eval_vln`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EvalVlnRequest {
    /// Start a new episode with `instruction` (StreamVLN's `reset`).
    pub reset: bool,
    /// The instruction (needed with `reset`, or for the first request).
    pub instruction: Option<String>,
    /// Which robot (an adanav extension; default: one shared robot, as StreamVLN's server).
    pub session: Option<String>,
}

/// Reply of `POST /eval_vln`: the primitives of one decision (0 stop, 1 forward 25 cm,
/// 2 left 15 deg, 3 right 15 deg).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalVlnReply {
    /// The primitives, in execution order.
    pub action: Vec<u8>,
}

/// Server facts a client configures itself from (`GET /v1/info`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServerInfo {
    /// The model's input width, pixels.
    pub frame_width: u32,
    /// The model's input height, pixels.
    pub frame_height: u32,
    /// The simulator settings the model was trained for (camera, step lengths), for
    /// `adanav sim-robot`.
    pub sim: SimSettings,
    /// The server's step budget per session.
    pub max_steps: u32,
    /// Root seed of the sessions' randomness.
    pub seed: u64,
    /// The trigger, e.g. "Always".
    pub trigger: String,
}

/// The simulator settings in [`ServerInfo`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SimSettings {
    /// Agent settings (forward step, turn angle, step budget, success distance).
    pub agent: adanav_sim::config::AgentConfig,
    /// Camera.
    pub camera: adanav_sim::render::Camera,
}

/// The JSON body of every error reply: `{"error": {"code": ..., "message": ...}}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorBody {
    /// The error.
    pub error: ErrorDetail,
}

/// See [`ErrorBody`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorDetail {
    /// A stable machine-readable code, e.g. `bad_image`, `unknown_session`.
    pub code: String,
    /// What went wrong and what to do.
    pub message: String,
}

/// A WebSocket message from the server: a session started, a step reply or an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum WsReply {
    /// A step.
    Step(Box<StepReply>),
    /// The session of the connection started.
    Created(SessionCreated),
    /// An error (the connection stays open).
    Error(ErrorBody),
}
