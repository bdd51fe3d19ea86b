//! Instruction-span decoding: a decoding constraint under which the clause a reasoning text
//! names after "now :" is a verbatim span of the instruction, as in every oracle summary
//! ("done 2 of 4 . now : turn left into the kitchen ."). The model's own distribution still
//! chooses: where the span starts (any instruction word), and at each later token whether to
//! continue it (the instruction word that follows one of the matching spans) or to end it
//! ("."). Everything outside the clause is decoded freely.
//!
//! Why: the action head learned to read the oracle's clauses, which are instruction spans;
//! free decoding paraphrases them ("veer left" for "bear left") and names landmarks the
//! instruction does not. This is grammar-constrained decoding (as serving engines' guided
//! decoding), restricted to where the format requires a copy; it adds no information the
//! model does not have, since the instruction is in its prompt.

/// The state of one constrained generation; feed it every picked token with [`advance`].
///
/// [`advance`]: SpanConstraint::advance
#[derive(Debug, Clone)]
pub struct SpanConstraint<'a> {
    source: &'a [u32],
    trigger: [u32; 2],
    end: u32,
    prev: Option<u32>,
    state: State,
}

#[derive(Debug, Clone)]
enum State {
    Free,
    /// Inside a span: `next` holds the instruction positions that may come next (one per
    /// matching span), `len` the tokens copied so far.
    Span {
        next: Vec<usize>,
        len: usize,
    },
}

impl<'a> SpanConstraint<'a> {
    /// A constraint copying from `source` (the instruction's ids) after the two-token
    /// `trigger` ("now", ":"), ending a span with `end` (".").
    pub fn new(source: &'a [u32], trigger: [u32; 2], end: u32) -> SpanConstraint<'a> {
        SpanConstraint {
            source,
            trigger,
            end,
            prev: None,
            state: State::Free,
        }
    }

    /// The tokens allowed next, `None` where decoding is free. Inside a span: the words that
    /// continue a matching span, and `end` once at least one word was copied (or when no
    /// span can continue).
    pub fn allowed(&self) -> Option<Vec<u32>> {
        let State::Span { next, len } = &self.state else {
            return None;
        };
        // A span never starts with the end token (an empty clause).
        let mut ids: Vec<u32> = next
            .iter()
            .map(|&i| self.source[i])
            .filter(|&t| *len > 0 || t != self.end)
            .collect();
        if *len > 0 || ids.is_empty() {
            ids.push(self.end);
        }
        ids.sort_unstable();
        ids.dedup();
        Some(ids)
    }

    /// Records the token just generated.
    pub fn advance(&mut self, token: u32) {
        self.state = match std::mem::replace(&mut self.state, State::Free) {
            State::Free if self.prev == Some(self.trigger[0]) && token == self.trigger[1] => {
                State::Span {
                    next: (0..self.source.len()).collect(),
                    len: 0,
                }
            }
            State::Free => State::Free,
            State::Span { .. } if token == self.end => State::Free,
            State::Span { next, len } => State::Span {
                next: next
                    .into_iter()
                    .filter(|&i| self.source[i] == token)
                    .map(|i| i + 1)
                    .filter(|&i| i < self.source.len())
                    .collect(),
                len: len + 1,
            },
        };
        self.prev = Some(token);
    }

    /// `logits` with every token outside [`allowed`](Self::allowed) set to -inf (a copy;
    /// unchanged where decoding is free).
    pub fn mask(&self, logits: &[f32]) -> Vec<f32> {
        self.masked(logits).unwrap_or_else(|| logits.to_vec())
    }

    /// [`mask`](Self::mask), `None` where decoding is free (no copy is made then).
    pub fn masked(&self, logits: &[f32]) -> Option<Vec<f32>> {
        let ids = self.allowed()?;
        let mut out = vec![f32::NEG_INFINITY; logits.len()];
        for id in ids {
            if let (Some(o), Some(&l)) = (out.get_mut(id as usize), logits.get(id as usize)) {
                *o = l;
            }
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Ids: 0 "." 1 "now" 2 ":" 3 "turn" 4 "left" 5 "walk" 6 "right" 7 "done"
    const INSTR: [u32; 7] = [3, 4, 0, 5, 0, 3, 6];

    fn run(picks: &[u32]) -> Vec<Option<Vec<u32>>> {
        let mut c = SpanConstraint::new(&INSTR, [1, 2], 0);
        picks
            .iter()
            .map(|&t| {
                let a = c.allowed();
                c.advance(t);
                a
            })
            .collect()
    }

    #[test]
    fn only_the_clause_after_now_is_constrained() {
        // "done . now : turn right ." (right follows the second "turn" only)
        let a = run(&[7, 0, 1, 2, 3, 6, 0, 7]);
        assert_eq!(a[0], None);
        assert_eq!(a[3], None, "':' itself is free");
        assert_eq!(
            a[4],
            Some(vec![3, 4, 5, 6]),
            "any instruction word but the end starts it"
        );
        assert_eq!(
            a[5],
            Some(vec![0, 4, 6]),
            "after 'turn': left, right, or the end"
        );
        assert_eq!(a[6], Some(vec![0]), "the instruction ends after 'right'");
        assert_eq!(a[7], None, "free again after the end");
    }

    #[test]
    fn a_colon_without_now_starts_nothing() {
        assert!(run(&[2, 3, 4]).iter().all(Option::is_none));
    }

    #[test]
    fn masking_keeps_allowed_logits_and_picks_within_them() {
        let mut c = SpanConstraint::new(&INSTR, [1, 2], 0);
        c.advance(1);
        c.advance(2);
        c.advance(5); // "walk": only "." follows it in the instruction
        let logits = [0.1, -1.0, 3.0, 2.0, 5.0, 1.0, 0.0, 4.0];
        let m = c.mask(&logits);
        assert_eq!(m[0], 0.1);
        assert!(m[1..].iter().all(|x| *x == f32::NEG_INFINITY));
        let free = SpanConstraint::new(&INSTR, [1, 2], 0).mask(&logits);
        assert_eq!(free, logits.to_vec());
    }
}
