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
//!
//! A reasoning call of a checkpoint with `reason_actions > 0` also reads the agent's own
//! last executed action texts, two words each ("forward 75 left 30 ..."), after the
//! memory: its own generated text, like a VLM's earlier answers in its chat context. A
//! summary of which instruction parts are done depends on the way travelled, which eight
//! frames sampled over the episode show poorly.

use adanav_eval::ReasoningMode;

use super::config::VlaConfig;
use super::tokenizer::{SpecialIds, VlaTokenizer};
use super::vla::{Piece, Sequence};
use adanav_model::error::Result;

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

    /// How many tokens [`Memory::tokens`] gives, without building them.
    pub fn token_len(&self) -> usize {
        self.texts.iter().flatten().map(|t| 1 + t.len()).sum()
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

/// The two words an executed action text contributes to a reasoning call's action
/// history: "forward N" or "left|right N" from a NaVILA action text ("move forward 75 cm",
/// "turn left 30 degrees"); `None` for "stop" and for text naming no movement (nothing was
/// executed). The same function reads the expert's executed texts in pretraining and the
/// model's own generated texts at inference, so both see one format.
pub fn action_history_words(text: &str) -> Option<String> {
    let words: Vec<&str> = text.split_whitespace().collect();
    let k = words
        .iter()
        .position(|w| matches!(*w, "forward" | "left" | "right"))?;
    let amount = words[k + 1..]
        .iter()
        .find(|w| !w.is_empty() && w.chars().all(|c| c.is_ascii_digit()))?;
    Some(format!("{} {amount}", words[k]))
}

/// The token ids of [`action_history_words`] of `text` (`None` where it names no movement).
pub fn action_history_ids(tok: &VlaTokenizer, text: &str) -> Result<Option<Vec<u32>>> {
    action_history_words(text)
        .map(|w| tok.encode(&w))
        .transpose()
}

/// Positions of a prompt without an action history (see [`build_prompt`]).
pub fn prompt_len(cfg: &VlaConfig, instruction: usize, memory: usize, history: usize) -> usize {
    // <bos> instruction <mem> memory <hist> history-frames <img> current-frame <task>
    1 + instruction + 1 + memory + 1 + history * cfg.history_tokens() + 1 + cfg.current_tokens() + 1
}

/// The action-history tokens of a reasoning call: the last `reason_actions` entries of
/// `executed` (each an action's [`action_history_words`] ids, oldest first), fewer when
/// the prompt of `fixed_len` positions plus a full reasoning text would otherwise pass
/// `max_seq` (the oldest go first). Empty for action calls and `reason_actions = 0`.
pub fn action_window(
    cfg: &VlaConfig,
    task: Task,
    fixed_len: usize,
    executed: &[Vec<u32>],
) -> Vec<u32> {
    if cfg.reason_actions == 0 || matches!(task, Task::Act) || executed.is_empty() {
        return Vec::new();
    }
    // One position for the <act> tag that opens the block.
    let mut room = cfg
        .max_seq
        .saturating_sub(fixed_len + cfg.max_reason_tokens + 1);
    let mut start = executed.len();
    while start > 0 && executed.len() - start < cfg.reason_actions {
        let n = executed[start - 1].len();
        if n > room {
            break;
        }
        room -= n;
        start -= 1;
    }
    executed[start..].concat()
}

/// A frame reference of a prompt: its index in the call's frame batch and its env step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameRef {
    /// Index into the batch's frame tokens (current or history role).
    pub frame: usize,
    /// Env step the frame was taken at.
    pub step: usize,
}

/// Position of the instruction's first token in every prompt (right after `<bos>`): the
/// copy head's source.
pub const INSTRUCTION_START: usize = 1;

/// The prompt of one call: instruction, memory, the action history (`actions`, from
/// [`action_window`]; after an `<act>` tag, absent when empty), history frames (oldest
/// first), current frame, task token.
pub fn build_prompt(
    special: &SpecialIds,
    instruction: &[u32],
    memory: &Memory,
    actions: &[u32],
    history: &[FrameRef],
    current: FrameRef,
    task: Task,
) -> Sequence {
    let mut head = Vec::with_capacity(instruction.len() + 2);
    head.push(special.bos);
    head.extend_from_slice(instruction);
    head.push(special.mem);
    head.extend(memory.tokens(special));
    if !actions.is_empty() {
        head.push(special.act);
        head.extend_from_slice(actions);
    }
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

    #[test]
    fn action_history_words_keep_direction_and_amount() {
        assert_eq!(
            action_history_words("move forward 75 cm").as_deref(),
            Some("forward 75")
        );
        assert_eq!(
            action_history_words("turn left 30 degrees").as_deref(),
            Some("left 30")
        );
        assert_eq!(
            action_history_words("turn right 15 degrees").as_deref(),
            Some("right 15")
        );
        assert_eq!(action_history_words("stop"), None);
        assert_eq!(action_history_words("move forward"), None);
        assert_eq!(action_history_words(""), None);
    }

    #[test]
    fn action_window_keeps_the_latest_entries_that_fit() {
        let mut cfg = VlaConfig {
            reason_actions: 3,
            max_seq: 100,
            max_reason_tokens: 10,
            ..VlaConfig::default()
        };
        let executed: Vec<Vec<u32>> = (0..5).map(|i| vec![i, 100 + i]).collect();
        let reason = Task::Reason(ReasoningMode::Summary);
        assert_eq!(
            action_window(&cfg, reason, 20, &executed),
            vec![2, 102, 3, 103, 4, 104]
        );
        assert!(action_window(&cfg, Task::Act, 20, &executed).is_empty());
        // 100 - (85 + 10 + 1) = 4 positions: two entries.
        assert_eq!(
            action_window(&cfg, reason, 85, &executed),
            vec![3, 103, 4, 104]
        );
        assert!(action_window(&cfg, reason, 95, &executed).is_empty());
        cfg.reason_actions = 0;
        assert!(action_window(&cfg, reason, 20, &executed).is_empty());
    }

    #[test]
    fn the_action_history_sits_between_memory_and_frames() {
        let special = SpecialIds {
            pad: 0,
            unk: 1,
            bos: 2,
            eos: 3,
            mem: 4,
            hist: 5,
            img: 6,
            act: 7,
            modes: [8, 9, 10, 11],
        };
        let cur = FrameRef { frame: 0, step: 0 };
        let task = Task::Reason(ReasoningMode::Summary);
        let with = build_prompt(
            &special,
            &[20],
            &Memory::default(),
            &[30, 31],
            &[],
            cur,
            task,
        );
        assert_eq!(with[0], Piece::Text(vec![2, 20, 4, 7, 30, 31, 5]));
        let without = build_prompt(&special, &[20], &Memory::default(), &[], &[], cur, task);
        assert_eq!(without[0], Piece::Text(vec![2, 20, 4, 5]));
    }
}
