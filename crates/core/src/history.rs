//! The entropy history H_<=t (AdaNav Eq. 6 input): the step entropies so far and a
//! fixed-length feature vector the UAR block reads.
//!
//! Feature layout ([`EntropyHistory::features`], length `BASE_FEATURES + |M| + 1`):
//!
//! | index | feature | unit / range |
//! |---|---|---|
//! | 0 | current H_t | nats |
//! | 1 | running mean of H_1..H_t (this is also the prior's H_score) | nats |
//! | 2 | running max of H_1..H_t | nats |
//! | 3 | EMA with factor `ema_alpha` (EMA_1 = H_1, EMA_t = a H_t + (1-a) EMA_{t-1}) | nats |
//! | 4 | recent slope: least-squares slope of the last `slope_window` values, 0 with < 2 | nats / step |
//! | 5 | steps since the last reasoning call (or since the start), min(s, cap) / cap | [0, 1] |
//! | 6.. | one-hot of the last reasoning mode's output index (index 0 = none so far) | {0, 1} |
//!
//! With `progress_features` (not the paper's; off by default so that blocks trained without
//! them keep loading) four more follow the one-hot. They let a linear block tell *when* in an
//! episode it is, which the capped counter above cannot once it saturates: a block that has
//! not reasoned sees decision 12 and decision 30 alike, while the decisions that pay (the
//! approach to the goal, where the stop is decided) lie late in an episode whose length
//! scales with its instruction.
//!
//! | index | feature | unit / range |
//! |---|---|---|
//! | +0 | decisions taken so far / 40 (uncapped) | >= 0 |
//! | +1 | instruction length in words / 40 | >= 0 |
//! | +2 | the draft action of this decision is STOP | {0, 1} |
//! | +3 | reasoning calls so far / 5 (uncapped) | >= 0 |
//! | +4 | r = forward steps executed / instruction words, capped at 3 | [0, 3] |
//! | +5 | r^2 | [0, 9] |
//!
//! A linear logit over +0 and +1 places its boundary at "decisions ~ c x words", i.e. at a
//! fixed share of the expected path. r is a sharper reading of how far along the path the
//! agent is (a path's length grows with its instruction's; measured on the default
//! dataset without reasoning, the share of decisions within 3 m of the goal rises from 0
//! at r < 0.2 to about 0.4 at r ~ 1 and falls beyond), and r with r^2 let a linear logit
//! place a bump over it.
//!
//! All entries are empty-history safe (0 before the first step). The history stores the
//! draft entropies, i.e. those of the action generated before any reasoning at that step,
//! because they are what the trigger decides on and are comparable across steps.

use serde::{Deserialize, Serialize};

/// Number of features before the last-mode one-hot.
pub const BASE_FEATURES: usize = 6;

/// Number of progress features after the one-hot (with `progress_features`).
pub const PROGRESS_FEATURES: usize = 6;

/// Scale of the decision count and of the instruction length (both per 40).
const PROGRESS_SCALE: f64 = 40.0;

/// Scale of the reasoning-call count (per 5).
const CALLS_SCALE: f64 = 5.0;

/// Settings of the history features.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HistoryConfig {
    /// EMA factor a in (0, 1] (default: 0.3).
    pub ema_alpha: f64,
    /// Number of recent values for the slope, >= 2 (default: 4).
    pub slope_window: usize,
    /// Steps-since-reasoning saturation, steps (default: 10).
    pub steps_cap: u32,
    /// Append the progress features (decision count, instruction length, draft is STOP,
    /// calls so far; default: false, the paper's inputs).
    pub progress_features: bool,
}

impl Default for HistoryConfig {
    fn default() -> Self {
        HistoryConfig {
            ema_alpha: 0.3,
            slope_window: 4,
            steps_cap: 10,
            progress_features: false,
        }
    }
}

/// The entropy history of one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EntropyHistory {
    cfg: HistoryConfig,
    num_outputs: usize,
    values: Vec<f64>,
    sum: f64,
    max: f64,
    ema: f64,
    steps_since_reasoning: u32,
    last_mode: usize,
    decisions: u32,
    calls: u32,
    instruction_words: usize,
    draft_stop: bool,
    forward_steps: u32,
}

impl EntropyHistory {
    /// An empty history for a UAR block with `num_outputs` outputs (|M| + 1).
    pub fn new(cfg: HistoryConfig, num_outputs: usize) -> Self {
        EntropyHistory {
            cfg,
            num_outputs,
            values: Vec::new(),
            sum: 0.0,
            max: 0.0,
            ema: 0.0,
            steps_since_reasoning: 0,
            last_mode: 0,
            decisions: 0,
            calls: 0,
            instruction_words: 0,
            draft_stop: false,
            forward_steps: 0,
        }
    }

    /// An empty history that knows the episode's instruction (its length is a progress
    /// feature).
    pub fn for_instruction(cfg: HistoryConfig, num_outputs: usize, instruction: &str) -> Self {
        EntropyHistory {
            instruction_words: instruction.split_whitespace().count(),
            ..EntropyHistory::new(cfg, num_outputs)
        }
    }

    /// Length of the feature vector: `BASE_FEATURES + num_outputs`, plus
    /// `PROGRESS_FEATURES` with `cfg.progress_features`.
    pub fn feature_len(cfg: &HistoryConfig, num_outputs: usize) -> usize {
        BASE_FEATURES
            + num_outputs
            + if cfg.progress_features {
                PROGRESS_FEATURES
            } else {
                0
            }
    }

    /// Counts an executed primitive (forward steps are a progress feature).
    pub fn note_primitive(&mut self, forward: bool) {
        if forward {
            self.forward_steps = self.forward_steps.saturating_add(1);
        }
    }

    /// Marks whether the current decision's draft action is STOP (before the trigger reads
    /// the features; reset by [`EntropyHistory::record_decision`]).
    pub fn set_draft_stop(&mut self, stop: bool) {
        self.draft_stop = stop;
    }

    /// Appends the entropy of a new decision step.
    pub fn push(&mut self, h: f64) {
        let h = if h.is_finite() { h } else { 0.0 };
        if self.values.is_empty() {
            self.ema = h;
            self.max = h;
        } else {
            let a = self.cfg.ema_alpha;
            self.ema = a * h + (1.0 - a) * self.ema;
            self.max = self.max.max(h);
        }
        self.sum += h;
        self.values.push(h);
    }

    /// Records the outcome of the decision at the current step: `mode_index` 0 means no
    /// reasoning (the counter grows), otherwise the counter resets and the mode is kept.
    pub fn record_decision(&mut self, mode_index: usize) {
        self.decisions = self.decisions.saturating_add(1);
        self.draft_stop = false;
        if mode_index == 0 {
            self.steps_since_reasoning = self.steps_since_reasoning.saturating_add(1);
        } else {
            self.steps_since_reasoning = 0;
            self.last_mode = mode_index;
            self.calls = self.calls.saturating_add(1);
        }
    }

    /// The step entropies so far.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// Running mean (0 when empty): the prior's H_score.
    pub fn mean(&self) -> f64 {
        if self.values.is_empty() {
            0.0
        } else {
            self.sum / self.values.len() as f64
        }
    }

    /// Least-squares slope of the last `slope_window` values (0 with fewer than 2).
    pub fn slope(&self) -> f64 {
        let w = self.cfg.slope_window.max(2).min(self.values.len());
        if w < 2 {
            return 0.0;
        }
        let ys = &self.values[self.values.len() - w..];
        let n = w as f64;
        let mx = (n - 1.0) / 2.0;
        let my = ys.iter().sum::<f64>() / n;
        let (mut sxy, mut sxx) = (0.0, 0.0);
        for (i, y) in ys.iter().enumerate() {
            let dx = i as f64 - mx;
            sxy += dx * (y - my);
            sxx += dx * dx;
        }
        sxy / sxx
    }

    /// The feature vector documented in the module doc.
    pub fn features(&self) -> Vec<f32> {
        let current = self.values.last().copied().unwrap_or(0.0);
        let cap = self.cfg.steps_cap.max(1);
        let since = self.steps_since_reasoning.min(cap) as f64 / cap as f64;
        let mut f = vec![
            current as f32,
            self.mean() as f32,
            self.max as f32,
            self.ema as f32,
            self.slope() as f32,
            since as f32,
        ];
        let mut one_hot = vec![0.0f32; self.num_outputs];
        if let Some(x) = one_hot.get_mut(self.last_mode) {
            *x = 1.0;
        }
        f.extend(one_hot);
        if self.cfg.progress_features {
            f.extend([
                (self.decisions as f64 / PROGRESS_SCALE) as f32,
                (self.instruction_words as f64 / PROGRESS_SCALE) as f32,
                if self.draft_stop { 1.0 } else { 0.0 },
                (self.calls as f64 / CALLS_SCALE) as f32,
            ]);
            let r = (self.forward_steps as f64 / self.instruction_words.max(1) as f64).min(3.0);
            f.extend([r as f32, (r * r) as f32]);
        }
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn features_by_hand() {
        let mut h = EntropyHistory::new(HistoryConfig::default(), 3);
        assert_eq!(
            h.features(),
            vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]
        );
        // Values 1, 2, 3, 4 (slope window 4 -> slope exactly 1).
        for v in [1.0, 2.0, 3.0, 4.0] {
            h.push(v);
            h.record_decision(0);
        }
        // EMA: 1 -> 0.3*2+0.7*1 = 1.3 -> 0.3*3+0.7*1.3 = 1.81 -> 0.3*4+0.7*1.81 = 2.467.
        let f = h.features();
        assert_eq!(f[0], 4.0);
        assert_eq!(f[1], 2.5);
        assert_eq!(f[2], 4.0);
        assert!((f[3] - 2.467).abs() < 1e-6);
        assert!((f[4] - 1.0).abs() < 1e-6);
        assert!((f[5] - 0.4).abs() < 1e-6); // 4 steps / cap 10
        h.push(0.5);
        h.record_decision(2);
        let f = h.features();
        assert_eq!(f[2], 4.0);
        assert_eq!(f[5], 0.0);
        assert_eq!(&f[6..], &[0.0, 0.0, 1.0]);
        // Slope over the last 4: 2, 3, 4, 0.5 -> cov/var = (-1.5*-1.375 - 0.5*-0.375
        // + 0.5*0.625 + 1.5*-2.875) / 5 = (2.0625 + 0.1875 + 0.3125 - 4.3125) / 5 = -0.35.
        assert!((h.slope() + 0.35).abs() < 1e-12);
        assert_eq!(
            EntropyHistory::feature_len(&HistoryConfig::default(), 3),
            f.len()
        );
    }

    #[test]
    fn progress_features_by_hand() {
        let cfg = HistoryConfig {
            progress_features: true,
            ..HistoryConfig::default()
        };
        let mut h = EntropyHistory::for_instruction(cfg, 2, "walk past the sofa and stop");
        assert_eq!(EntropyHistory::feature_len(&cfg, 2), 14);
        let f = h.features();
        assert_eq!(f.len(), 14);
        // 0 decisions, 6 words / 40, no STOP draft, 0 calls, no forward steps.
        assert_eq!(&f[8..], &[0.0, 0.15, 0.0, 0.0, 0.0, 0.0]);
        for fwd in [true, false, true, true] {
            h.note_primitive(fwd);
        }
        // 3 forward steps / 6 words = 0.5.
        assert_eq!(&h.features()[12..], &[0.5, 0.25]);
        for (i, stop) in [(0, false), (1, false), (0, true)] {
            h.push(1.0);
            h.set_draft_stop(stop);
            if stop {
                assert_eq!(h.features()[10], 1.0);
            }
            h.record_decision(i);
        }
        let f = h.features();
        // 3 decisions, the STOP mark cleared by the decision, 1 call / 5.
        assert_eq!(&f[8..12], &[0.075, 0.15, 0.0, 0.2]);
        // Past the steps-since cap the decision count still moves.
        for _ in 0..30 {
            h.push(1.0);
            h.record_decision(0);
        }
        assert_eq!(h.features()[5], 1.0);
        assert!((h.features()[8] - 33.0 / 40.0).abs() < 1e-6);
    }
}
