//! Throughput of a run: env steps, decisions and calls per second of an in-process model
//! ([`StepThroughput`], from a run's records) or requests and tokens per second of a server
//! ([`Throughput`]), written to `DIR/throughput.json`.

use std::path::Path;

use adanav_eval::EpisodeRecord;
use adanav_model::openai::ClientStats;
use serde::Serialize;

use crate::error::{file_err, EvalRunError};

/// Rollout throughput of an in-process model (the embedded VLA), from the records of a
/// run that was not resumed (`records`) and its wall time.
#[derive(Debug, Clone, Serialize)]
pub struct StepThroughput {
    /// Episodes.
    pub episodes: usize,
    /// Wall time, seconds.
    pub wall_s: f64,
    /// Env steps taken (primitives, STOP included).
    pub env_steps: u64,
    /// Model decisions (agent steps).
    pub decisions: u64,
    /// Env steps per second over the run.
    pub env_steps_per_s: f64,
    /// Decisions per second over the run.
    pub decisions_per_s: f64,
    /// Reasoning calls.
    pub reasoning_calls: u64,
    /// Mean model time of a decision without reasoning (one action call), milliseconds.
    pub action_step_ms: f64,
    /// Mean model time of a decision with reasoning (action + reasoning + action), ms.
    pub reasoning_step_ms: f64,
    /// Mean tokens decoded by an action call.
    pub action_tokens_per_call: f64,
    /// Mean tokens decoded by a reasoning call.
    pub reasoning_tokens_per_call: f64,
    /// Mean share of the batch slots busy per env step (from [`EvalSummary`]; `None` when
    /// not known, e.g. throughput rebuilt from records alone).
    pub slot_occupancy: Option<f64>,
}

impl StepThroughput {
    /// Counts over `records` (each env step counted from the episode's steps_taken metric
    /// when scored, else from its step records).
    pub fn from_records(records: &[EpisodeRecord], wall_s: f64) -> StepThroughput {
        let mut t = StepThroughput {
            episodes: records.len(),
            wall_s,
            env_steps: 0,
            decisions: 0,
            env_steps_per_s: 0.0,
            decisions_per_s: 0.0,
            reasoning_calls: 0,
            action_step_ms: 0.0,
            reasoning_step_ms: 0.0,
            action_tokens_per_call: 0.0,
            reasoning_tokens_per_call: 0.0,
            slot_occupancy: None,
        };
        let (mut a_ms, mut a_n, mut r_ms, mut r_n, mut a_tok, mut r_tok) =
            (0f64, 0u64, 0f64, 0u64, 0u64, 0u64);
        for r in records {
            t.env_steps += r
                .metrics
                .map(|m| m.steps_taken as u64)
                .unwrap_or(r.steps.len() as u64);
            // Steps that only drained queued primitives made no model call.
            for s in r
                .steps
                .iter()
                .filter(|s| s.action_text.is_some() || s.entropy.is_some())
            {
                t.decisions += 1;
                a_tok += s.action_tokens as u64;
                if s.mode.is_some() {
                    r_ms += s.model_ms;
                    r_n += 1;
                    r_tok += s.reasoning_tokens as u64;
                } else {
                    a_ms += s.model_ms;
                    a_n += 1;
                }
            }
        }
        let div = |a: f64, b: f64| if b > 0.0 { a / b } else { 0.0 };
        t.reasoning_calls = r_n;
        t.env_steps_per_s = div(t.env_steps as f64, wall_s);
        t.decisions_per_s = div(t.decisions as f64, wall_s);
        t.action_step_ms = div(a_ms, a_n as f64);
        t.reasoning_step_ms = div(r_ms, r_n as f64);
        t.action_tokens_per_call = div(a_tok as f64, t.decisions as f64);
        t.reasoning_tokens_per_call = div(r_tok as f64, r_n as f64);
        t
    }

    /// Human-readable lines.
    pub fn table(&self) -> String {
        let occupancy = self
            .slot_occupancy
            .map(|o| format!(" | slots {:.0} % busy", 100.0 * o))
            .unwrap_or_default();
        format!(
            "throughput: {} episodes in {:.2} s | {:.0} env steps/s | {:.1} decisions/s{}\n\
             model time per decision: {:.2} ms without reasoning, {:.2} ms with reasoning ({} reasoning calls) | tokens per call: action {:.1}, reasoning {:.1}\n",
            self.episodes,
            self.wall_s,
            self.env_steps_per_s,
            self.decisions_per_s,
            occupancy,
            self.action_step_ms,
            self.reasoning_step_ms,
            self.reasoning_calls,
            self.action_tokens_per_call,
            self.reasoning_tokens_per_call
        )
    }
}

/// Throughput of a run (written to throughput.json).
#[derive(Debug, Clone, Serialize)]
pub struct Throughput {
    /// Episodes run now.
    pub episodes: usize,
    /// Wall time, seconds.
    pub wall_s: f64,
    /// Successful requests per second.
    pub requests_per_s: f64,
    /// Completion tokens per second.
    pub completion_tokens_per_s: f64,
    /// Prompt tokens per second.
    pub prompt_tokens_per_s: f64,
    /// The raw counters.
    pub stats: ClientStats,
}

impl Throughput {
    /// Rates from counters over `wall_s`.
    pub fn new(episodes: usize, wall_s: f64, stats: ClientStats) -> Throughput {
        let per = |x: u64| if wall_s > 0.0 { x as f64 / wall_s } else { 0.0 };
        Throughput {
            episodes,
            wall_s,
            requests_per_s: per(stats.requests),
            completion_tokens_per_s: per(stats.completion_tokens),
            prompt_tokens_per_s: per(stats.prompt_tokens),
            stats,
        }
    }

    /// Human-readable lines.
    pub fn table(&self) -> String {
        let s = &self.stats;
        format!(
            "throughput: {} episodes in {:.2} s | {:.2} requests/s | {:.1} completion tokens/s | {:.1} prompt tokens/s\n\
             requests {} (action {}, reasoning {}), retries {}, failures {}, parse failures {}, replies without logprobs {}, action spans not found {}\n",
            self.episodes, self.wall_s, self.requests_per_s, self.completion_tokens_per_s,
            self.prompt_tokens_per_s, s.requests, s.action_calls, s.reasoning_calls, s.retries,
            s.failures, s.parse_failures, s.missing_logprobs, s.span_misses
        )
    }
}

/// Writes `DIR/throughput.json` atomically.
pub fn write_throughput(dir: &Path, t: &Throughput) -> Result<(), EvalRunError> {
    let path = dir.join("throughput.json");
    let json = serde_json::to_string_pretty(t).map_err(|e| file_err(&path, e))?;
    adanav_sim::write_atomic(&path, json.as_bytes()).map_err(|e| file_err(&path, e))
}
