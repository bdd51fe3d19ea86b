//! Self-taught reasoning texts for pretraining (STaR, Zelikman et al. 2022, in its online
//! form): at a reasoning example's decision the weights being trained sample several texts
//! of their own; a text is kept as the example's target only if it is *useful*, else the
//! oracle's text stays the target (STaR's rationalization with the answer as the hint).
//!
//! Useful means what a summary is for: the action head reading it in its memory gives the
//! expert's actions at the text's decision and the next `horizon` ones a log-likelihood at
//! least as high as reading the oracle's text. STaR keeps the rationales after which the
//! answer is right; here the answer is the next few actions, scored on the same poses with
//! teacher forcing, so the test needs no rollout. Why it may pay: the oracle's texts are
//! right, but the model cannot learn every field from what it sees (the clause count off the
//! path stays near 30 % right), and a text it can produce that still makes its head act
//! right is worth more to it than a right text it can only imitate badly.
//!
//! Every sample is drawn from a generator seeded by (seed, batch), apart from the batch's own
//! draws, so a run with the option builds the same examples as one without (it renders the
//! few extra frames its checks read, which the vision loss also sees) and stays resumable
//! bit for bit.

use adanav_eval::ReasoningMode;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::checkpoint::LoadedVla;
use super::decode::sample;
use super::prompt::{build_prompt, FrameRef, Memory, Task, INSTRUCTION_START};
use super::span::SpanConstraint;
use super::vision::FrameTokens;
use super::vla::{CopySpan, Sequence};
use adanav_model::error::{ModelError, Result};

/// The `[self_taught]` table of a pretraining config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SelfTaughtConfig {
    /// Most reasoning examples per batch whose target may become an own text (default 6):
    /// bounds the cost (`samples` generations and `(samples + 1) * (horizon + 1)` scored
    /// action texts each).
    pub per_batch: usize,
    /// Own texts sampled per example (default 4).
    pub samples: usize,
    /// Sampling temperature of the own texts (default 1.0; the instruction-span constraint
    /// and the copy head apply as at inference).
    pub temperature: f64,
    /// Decisions after the text's own whose expert actions score it (default 2).
    pub horizon: usize,
    /// The modes whose examples may be self-taught (default the summary, the default
    /// pairing's mode).
    pub modes: Vec<ReasoningMode>,
}

impl Default for SelfTaughtConfig {
    fn default() -> Self {
        SelfTaughtConfig {
            per_batch: 6,
            samples: 4,
            temperature: 1.0,
            horizon: 2,
            modes: vec![ReasoningMode::Summary],
        }
    }
}

impl SelfTaughtConfig {
    /// Refuses settings that would make the pass do nothing or sample from nothing.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &'static str, problem: String| {
            Err(ModelError::Config {
                field,
                problem: format!("{problem} (in [self_taught])"),
            })
        };
        if self.per_batch == 0 {
            return bad(
                "per_batch",
                "0: give at least 1, or leave [self_taught] out".into(),
            );
        }
        if self.samples == 0 {
            return bad("samples", "0: give at least 1 own text per example".into());
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return bad(
                "temperature",
                format!("{}: give a positive temperature", self.temperature),
            );
        }
        if self.modes.is_empty() {
            return bad(
                "modes",
                "empty: name at least one mode, e.g. [\"summary\"]".into(),
            );
        }
        Ok(())
    }
}

/// One action decision a candidate text is scored on.
#[derive(Debug, Clone)]
pub struct ActionCheck {
    /// The decision's history frames.
    pub history: Vec<FrameRef>,
    /// Its current frame.
    pub current: FrameRef,
    /// The expert's action text ids there.
    pub target: Vec<u32>,
}

/// A reasoning example whose target may become an own text.
#[derive(Debug, Clone)]
pub struct SelfTaughtExample {
    /// Index of the reasoning example in its batch.
    pub reason: usize,
    /// Its trajectory's tokenized instruction (the copy source and the action prompts').
    pub instruction: Vec<u32>,
    /// Its mode.
    pub mode: ReasoningMode,
    /// The reasoning prompt, without the target.
    pub prompt: Sequence,
    /// The oracle's text (the target unless an own text is kept).
    pub oracle: Vec<u32>,
    /// The decision itself and up to `horizon` after it.
    pub checks: Vec<ActionCheck>,
}

/// What the pass did with one example.
#[derive(Debug, Clone, PartialEq)]
pub struct SelfTaughtOutcome {
    /// The own text kept as the target, if any.
    pub kept: Option<Vec<u32>>,
    /// Score (summed log-likelihood of the expert's actions) reading the oracle's text.
    pub oracle_score: f64,
    /// Score of each sample, in sampling order.
    pub sample_scores: Vec<f64>,
}

/// The filter: the best-scoring sample (the first on ties), kept only if it scores at
/// least the oracle's text; `None` keeps the oracle's text as the target.
pub fn select(sample_scores: &[f64], oracle_score: f64) -> Option<usize> {
    let mut best: Option<usize> = None;
    for (i, &s) in sample_scores.iter().enumerate() {
        if s.is_finite() && best.is_none_or(|b| s > sample_scores[b]) {
            best = Some(i);
        }
    }
    best.filter(|&b| sample_scores[b] >= oracle_score)
}

/// Log-probability of `id` under `logits` (a log-softmax entry).
fn log_prob(logits: &[f32], id: u32) -> f64 {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
    let z: f64 = logits.iter().map(|&l| (l as f64 - m).exp()).sum();
    logits
        .get(id as usize)
        .map_or(f64::NEG_INFINITY, |&l| l as f64 - m - z.ln())
}

/// Summed log-likelihood of the expert's action texts (with their end token) at `checks`,
/// the action head reading `text` as its memory of `mode` (teacher forced, no gradient).
pub fn usefulness(
    net: &LoadedVla,
    ex: &SelfTaughtExample,
    text: &[u32],
    frames: &FrameTokens,
) -> Result<f64> {
    let special = *net.tokenizer.special();
    let mut mem = Memory::default();
    mem.set(ex.mode, text.to_vec());
    let mut total = 0.0;
    for c in &ex.checks {
        let prompt = build_prompt(
            &special,
            &ex.instruction,
            &mem,
            &[],
            &c.history,
            c.current,
            Task::Act,
        );
        let mut want = c.target.clone();
        want.push(special.eos);
        let mut k = 0;
        let mut lp = 0.0;
        let mut force = |logits: &[f32]| -> u32 {
            let id = want[k.min(want.len() - 1)];
            lp += log_prob(logits, id);
            k += 1;
            id
        };
        net.vla
            .generate(&prompt, Some(frames), special.eos, want.len(), &mut force)?;
        total += lp;
    }
    Ok(total)
}

/// The pass: samples `cfg.samples` own texts per example with the current weights, scores
/// them and the oracle's, and returns each example's outcome (in `examples` order).
pub fn self_taught_pass(
    net: &LoadedVla,
    cfg: &SelfTaughtConfig,
    examples: &[SelfTaughtExample],
    frames: &FrameTokens,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<SelfTaughtOutcome>> {
    if examples.is_empty() {
        return Ok(Vec::new());
    }
    let frames = FrameTokens {
        current: frames.current.detach(),
        history: frames.history.detach(),
    };
    let eos = net.tokenizer.special().eos;
    let max = net.vla.config().max_reason_tokens;
    let spans = super::decode::span_tokens(net);
    let mut out = Vec::with_capacity(examples.len());
    for ex in examples {
        let oracle_score = usefulness(net, ex, &ex.oracle, &frames)?;
        let mut texts = Vec::with_capacity(cfg.samples);
        let mut sample_scores = Vec::with_capacity(cfg.samples);
        for _ in 0..cfg.samples {
            let mut span = spans.map(|(t, e)| SpanConstraint::new(&ex.instruction, t, e));
            let mut pick = |logits: &[f32]| -> u32 {
                let masked = span.as_ref().and_then(|c| c.masked(logits));
                let t = sample(masked.as_deref().unwrap_or(logits), cfg.temperature, rng);
                if let Some(c) = span.as_mut() {
                    c.advance(t);
                }
                t
            };
            let copy = CopySpan {
                start: INSTRUCTION_START,
                ids: &ex.instruction,
            };
            let (ids, _) = net.vla.generate_copy(
                &ex.prompt,
                Some(&frames),
                eos,
                max,
                &mut pick,
                Some(copy),
            )?;
            sample_scores.push(usefulness(net, ex, &ids, &frames)?);
            texts.push(ids);
        }
        let kept = select(&sample_scores, oracle_score).map(|i| texts.swap_remove(i));
        out.push(SelfTaughtOutcome {
            kept,
            oracle_score,
            sample_scores,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_filter_keeps_the_best_sample_only_when_it_is_as_useful_as_the_oracles_text() {
        // The best of the samples beats the oracle's text: kept.
        assert_eq!(select(&[-3.0, -1.0, -2.0], -1.5), Some(1));
        // A tie with the oracle's text keeps the own text (it is as useful).
        assert_eq!(select(&[-3.0, -1.5], -1.5), Some(1));
        // Ties among samples: the first drawn.
        assert_eq!(select(&[-1.0, -1.0], -2.0), Some(0));
        // Every sample worse than the oracle's text: the oracle's stays the target.
        assert_eq!(select(&[-3.0, -2.5], -1.0), None);
        // No finite score (a text the head cannot score) is never kept.
        assert_eq!(select(&[f64::NEG_INFINITY, f64::NAN], -1e9), None);
        assert_eq!(select(&[], 0.0), None);
    }

    #[test]
    fn sampling_follows_the_tempered_distribution_and_never_draws_a_masked_token() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let logits = [0.0f32, (3.0f32).ln(), f32::NEG_INFINITY];
        let n = 20_000;
        let mut counts = [0usize; 3];
        for _ in 0..n {
            counts[sample(&logits, 1.0, &mut rng) as usize] += 1;
        }
        assert_eq!(counts[2], 0, "a masked token was drawn");
        let p1 = counts[1] as f64 / n as f64;
        assert!((p1 - 0.75).abs() < 0.02, "p(1) = {p1}, want 0.75");
        // A low temperature sharpens towards the argmax.
        let mut counts = [0usize; 3];
        for _ in 0..2_000 {
            counts[sample(&logits, 0.05, &mut rng) as usize] += 1;
        }
        assert!(counts[1] > 1_990, "{counts:?}");
    }

    #[test]
    fn log_prob_is_a_log_softmax_entry() {
        let lp = log_prob(&[0.0, 0.0, (2.0f32).ln()], 2);
        assert!((lp - 0.5f64.ln()).abs() < 1e-6, "{lp}");
        assert_eq!(log_prob(&[0.0], 5), f64::NEG_INFINITY);
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        for (cfg, field) in [
            (
                SelfTaughtConfig {
                    per_batch: 0,
                    ..Default::default()
                },
                "per_batch",
            ),
            (
                SelfTaughtConfig {
                    samples: 0,
                    ..Default::default()
                },
                "samples",
            ),
            (
                SelfTaughtConfig {
                    temperature: 0.0,
                    ..Default::default()
                },
                "temperature",
            ),
            (
                SelfTaughtConfig {
                    modes: vec![],
                    ..Default::default()
                },
                "modes",
            ),
        ] {
            match cfg.validate() {
                Err(ModelError::Config { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: {other:?}"),
            }
        }
        SelfTaughtConfig::default().validate().unwrap();
    }
}
