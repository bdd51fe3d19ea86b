//! What the embedded model's calls cost, by kind (action or reasoning): prompt positions
//! read, tokens generated, wall time and FLOPs, counted atomically by every slot thread
//! ([`crate::EmbeddedModel::call_stats`], what `adanav bench model` prints).

use serde::{Deserialize, Serialize};

use crate::prompt::Task;

/// Totals over one kind of call (see [`EmbeddedModel::call_stats`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CallTotals {
    /// Calls.
    pub calls: u64,
    /// Prompt positions read (text tokens plus visual tokens), summed over calls.
    pub prompt_tokens: u64,
    /// Tokens decoded (EOS included), summed over calls.
    pub generated_tokens: u64,
    /// Wall time inside the calls, seconds (slots run in parallel, so this sums the
    /// threads' times; a batch's time is shared equally by its calls).
    pub wall_s: f64,
    /// Floating-point operations (a multiply-add counts two) of the matrix products,
    /// attention and heads, the frame encodings counted with the action calls.
    #[serde(default)]
    pub flops: u64,
}

impl CallTotals {
    /// Mean prompt positions per call.
    pub fn prompt_per_call(&self) -> f64 {
        self.prompt_tokens as f64 / self.calls as f64
    }

    /// Mean decoded tokens per call.
    pub fn generated_per_call(&self) -> f64 {
        self.generated_tokens as f64 / self.calls as f64
    }

    /// Mean wall time per call, milliseconds.
    pub fn ms_per_call(&self) -> f64 {
        1e3 * self.wall_s / self.calls as f64
    }

    /// Mean floating-point operations per call, millions.
    pub fn mflops_per_call(&self) -> f64 {
        1e-6 * self.flops as f64 / self.calls as f64
    }
}

/// What the model's calls cost since the last [`EmbeddedModel::reset_call_stats`]: action
/// calls (on the action network) and reasoning calls (on the reasoner when there is one).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CallStats {
    /// Action calls.
    pub act: CallTotals,
    /// Reasoning calls.
    pub reason: CallTotals,
}

/// Lock-free counters behind [`CallStats`] (slot threads add to them concurrently).
#[derive(Debug, Default)]
pub(crate) struct CallCounters {
    act: [std::sync::atomic::AtomicU64; 5],
    reason: [std::sync::atomic::AtomicU64; 5],
}

impl CallCounters {
    /// One call of `task`: prompt positions read, tokens decoded, its share of the wall
    /// time and the floating-point operations it ran.
    pub(crate) fn add(&self, task: Task, prompt: usize, generated: usize, secs: f64, flops: u64) {
        use std::sync::atomic::Ordering::Relaxed;
        let c = self.of(task);
        c[0].fetch_add(1, Relaxed);
        c[1].fetch_add(prompt as u64, Relaxed);
        c[2].fetch_add(generated as u64, Relaxed);
        c[3].fetch_add((secs * 1e9) as u64, Relaxed);
        c[4].fetch_add(flops, Relaxed);
    }

    /// Work outside any call that belongs to calls of `task` (encoding a frame).
    pub(crate) fn add_flops(&self, task: Task, flops: u64) {
        self.of(task)[4].fetch_add(flops, std::sync::atomic::Ordering::Relaxed);
    }

    fn of(&self, task: Task) -> &[std::sync::atomic::AtomicU64; 5] {
        match task {
            Task::Act => &self.act,
            Task::Reason(_) => &self.reason,
        }
    }

    fn totals(c: &[std::sync::atomic::AtomicU64; 5]) -> CallTotals {
        use std::sync::atomic::Ordering::Relaxed;
        CallTotals {
            calls: c[0].load(Relaxed),
            prompt_tokens: c[1].load(Relaxed),
            generated_tokens: c[2].load(Relaxed),
            wall_s: c[3].load(Relaxed) as f64 * 1e-9,
            flops: c[4].load(Relaxed),
        }
    }

    /// The totals of each kind of call.
    pub(crate) fn stats(&self) -> CallStats {
        CallStats {
            act: Self::totals(&self.act),
            reason: Self::totals(&self.reason),
        }
    }

    /// Zeroes every counter.
    pub(crate) fn reset(&self) {
        use std::sync::atomic::Ordering::Relaxed;
        for a in self.act.iter().chain(&self.reason) {
            a.store(0, Relaxed);
        }
    }
}
