//! The prompts of the embedded model's two calls, shared by pretraining and inference so
//! that both see exactly the same layout (see [`super::vla`] for the token layout):
//!
//! - an **action call** reads the last `action_history` frames before the current one
//!   (recent motion), the current frame and the reasoning memory;
//! - a **reasoning call** reads `reason_history` frames sampled evenly over the whole
//!   episode so far (like a VLM summarising the video), the current frame and the memory.
//!
//! The reasoning memory holds the latest text of each mode, in the fixed mode order
//! (AdaNav's reasoning r_<=t persists in the context; keeping one text per mode bounds the
//! context the way a VLM's window does).

use adanav_eval::ReasoningMode;

use super::config::VlaConfig;
use super::tokenizer::SpecialIds;
use super::vla::{Piece, Sequence};

/// What a call asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Task {
    /// An action text.
    Act,
    /// A reasoning text in a mode.
    Reason(ReasoningMode),
}

/// The reasoning memory: the latest text (token ids) of each mode.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Memory {
    texts: [Option<Vec<u32>>; 4],
}

fn mode_index(mode: ReasoningMode) -> usize {
    match mode {
        ReasoningMode::Description => 0,
        ReasoningMode::Summary => 1,
        ReasoningMode::ErrorCorrection => 2,
        ReasoningMode::Generic => 3,
    }
}

impl Memory {
    /// Keeps `ids` as the latest text of `mode`.
    pub fn set(&mut self, mode: ReasoningMode, ids: Vec<u32>) {
        self.texts[mode_index(mode)] = Some(ids);
    }

    /// The latest text of `mode`.
    pub fn get(&self, mode: ReasoningMode) -> Option<&[u32]> {
        self.texts[mode_index(mode)].as_deref()
    }

    /// Whether no text is kept.
    pub fn is_empty(&self) -> bool {
        self.texts.iter().all(|t| t.is_none())
    }

    /// The memory's tokens: `<mode> text` for each kept text, in mode order.
    pub fn tokens(&self, special: &SpecialIds) -> Vec<u32> {
        let mut out = Vec::new();
        for mode in ReasoningMode::ALL {
            if let Some(t) = self.get(mode) {
                out.push(special.mode(mode));
                out.extend_from_slice(t);
            }
        }
        out
    }
}

/// Indices (into the frames before the current one, `0..n_prev`) that a call of `task`
/// reads, oldest first.
pub fn history_indices(cfg: &VlaConfig, task: Task, n_prev: usize) -> Vec<usize> {
    if n_prev == 0 {
        return Vec::new();
    }
    match task {
        Task::Act => {
            let k = cfg.action_history.min(n_prev);
            (n_prev - k..n_prev).collect()
        }
        Task::Reason(_) => {
            let k = cfg.reason_history.min(n_prev);
            if k == n_prev {
                return (0..n_prev).collect();
            }
            // Evenly spaced over the whole history, always including the first and the
            // most recent frame.
            let mut v: Vec<usize> = (0..k)
                .map(|i| {
                    if k == 1 {
                        n_prev - 1
                    } else {
                        ((i as f64) * (n_prev - 1) as f64 / (k - 1) as f64).round() as usize
                    }
                })
                .collect();
            v.dedup();
            v
        }
    }
}

/// A frame reference of a prompt: its index in the call's frame batch and its env step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameRef {
    /// Index into the batch's frame tokens (current or history role).
    pub frame: usize,
    /// Env step the frame was taken at.
    pub step: usize,
}

/// The prompt of one call: instruction, memory, history frames (oldest first), current
/// frame, task token.
pub fn build_prompt(
    special: &SpecialIds,
    instruction: &[u32],
    memory: &Memory,
    history: &[FrameRef],
    current: FrameRef,
    task: Task,
) -> Sequence {
    let mut head = Vec::with_capacity(instruction.len() + 2);
    head.push(special.bos);
    head.extend_from_slice(instruction);
    head.push(special.mem);
    head.extend(memory.tokens(special));
    head.push(special.hist);
    let mut seq = vec![Piece::Text(head)];
    let n = history.len();
    for (i, h) in history.iter().enumerate() {
        seq.push(Piece::History {
            frame: h.frame,
            step: h.step,
            slot: n - 1 - i,
        });
    }
    seq.push(Piece::Text(vec![special.img]));
    seq.push(Piece::Current {
        frame: current.frame,
        step: current.step,
    });
    let task_token = match task {
        Task::Act => special.act,
        Task::Reason(m) => special.mode(m),
    };
    seq.push(Piece::Text(vec![task_token]));
    seq
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn history_windows() {
        let cfg = VlaConfig::default();
        assert_eq!(history_indices(&cfg, Task::Act, 0), Vec::<usize>::new());
        assert_eq!(history_indices(&cfg, Task::Act, 2), vec![0, 1]);
        assert_eq!(history_indices(&cfg, Task::Act, 10), vec![6, 7, 8, 9]);
        let r = history_indices(&cfg, Task::Reason(ReasoningMode::Summary), 100);
        assert_eq!(r.len(), 8);
        assert_eq!((r[0], r[7]), (0, 99));
        assert!(r.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(
            history_indices(&cfg, Task::Reason(ReasoningMode::Summary), 5),
            vec![0, 1, 2, 3, 4]
        );
    }
}
