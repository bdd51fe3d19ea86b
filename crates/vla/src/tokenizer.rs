//! The embedded model's word-level tokenizer, built with the `tokenizers` crate over the
//! words of our instructions, oracle reasoning texts and action texts, and saved as a
//! standard `tokenizer.json` (loadable by any Hugging Face tokenizers binding).
//!
//! Texts are normalised first (lowercase; punctuation split off; see
//! [`super::oracle::normalize_text`]) and split on whitespace; a word outside the
//! vocabulary becomes `<unk>`. Word ids are assigned in a fixed order (specials, then
//! words sorted), so the same corpus always gives the same file.

use std::collections::{BTreeSet, HashMap};
use std::path::Path;

use adanav_eval::ReasoningMode;
use tokenizers::models::wordlevel::WordLevel;
use tokenizers::pre_tokenizers::whitespace::WhitespaceSplit;
use tokenizers::Tokenizer;

use super::oracle::normalize_text;
use adanav_model::error::{ModelError, Result};

/// Special tokens, in id order (`<pad>` = 0).
pub const SPECIALS: [&str; 12] = [
    "<pad>",
    "<unk>",
    "<bos>",
    "<eos>",
    "<mem>",
    "<hist>",
    "<img>",
    "<act>",
    "<description>",
    "<summary>",
    "<error_correction>",
    "<generic>",
];

/// Ids of the special tokens.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SpecialIds {
    /// Padding.
    pub pad: u32,
    /// Unknown word.
    pub unk: u32,
    /// Start of the prompt.
    pub bos: u32,
    /// End of a generated text.
    pub eos: u32,
    /// Start of the reasoning memory.
    pub mem: u32,
    /// Start of the history frames.
    pub hist: u32,
    /// Start of the current frame.
    pub img: u32,
    /// Task token of an action call.
    pub act: u32,
    /// Task tokens of the reasoning modes (description, summary, error correction, generic).
    pub modes: [u32; 4],
}

impl SpecialIds {
    /// The task / memory tag token of a reasoning mode.
    pub fn mode(&self, mode: ReasoningMode) -> u32 {
        match mode {
            ReasoningMode::Description => self.modes[0],
            ReasoningMode::Summary => self.modes[1],
            ReasoningMode::ErrorCorrection => self.modes[2],
            ReasoningMode::Generic => self.modes[3],
        }
    }
}

/// The tokenizer and its special ids.
#[derive(Clone)]
pub struct VlaTokenizer {
    inner: Tokenizer,
    special: SpecialIds,
    vocab_size: usize,
}

impl std::fmt::Debug for VlaTokenizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VlaTokenizer")
            .field("vocab_size", &self.vocab_size)
            .finish()
    }
}

fn tk_err(e: impl std::fmt::Display) -> ModelError {
    ModelError::Tokenizer(e.to_string())
}

impl VlaTokenizer {
    /// Builds a tokenizer whose vocabulary is every word of `texts` (after normalisation).
    pub fn build<'a>(texts: impl IntoIterator<Item = &'a str>) -> Result<VlaTokenizer> {
        let mut words = BTreeSet::new();
        for t in texts {
            for w in normalize_text(t).split_whitespace() {
                words.insert(w.to_string());
            }
        }
        let mut vocab: HashMap<String, u32> = HashMap::new();
        for (i, s) in SPECIALS.iter().enumerate() {
            vocab.insert(s.to_string(), i as u32);
        }
        for w in words {
            if !vocab.contains_key(&w) {
                let id = vocab.len() as u32;
                vocab.insert(w, id);
            }
        }
        let model = WordLevel::builder()
            .vocab(vocab.into_iter().collect())
            .unk_token("<unk>".to_string())
            .build()
            .map_err(tk_err)?;
        let mut inner = Tokenizer::new(model);
        inner.with_pre_tokenizer(Some(WhitespaceSplit));
        Self::from_tokenizer(inner)
    }

    fn from_tokenizer(inner: Tokenizer) -> Result<VlaTokenizer> {
        let id = |s: &str| {
            inner
                .token_to_id(s)
                .ok_or_else(|| tk_err(format!("special token `{s}` missing from the vocabulary")))
        };
        let special = SpecialIds {
            pad: id("<pad>")?,
            unk: id("<unk>")?,
            bos: id("<bos>")?,
            eos: id("<eos>")?,
            mem: id("<mem>")?,
            hist: id("<hist>")?,
            img: id("<img>")?,
            act: id("<act>")?,
            modes: [
                id("<description>")?,
                id("<summary>")?,
                id("<error_correction>")?,
                id("<generic>")?,
            ],
        };
        let vocab_size = inner.get_vocab_size(true);
        Ok(VlaTokenizer {
            inner,
            special,
            vocab_size,
        })
    }

    /// Reads a `tokenizer.json`.
    pub fn load(path: &Path) -> Result<VlaTokenizer> {
        let bytes = std::fs::read(path).map_err(|e| ModelError::Checkpoint {
            path: path.to_path_buf(),
            problem: format!("cannot read the tokenizer: {e}"),
        })?;
        let inner = Tokenizer::from_bytes(bytes).map_err(|e| ModelError::Checkpoint {
            path: path.to_path_buf(),
            problem: format!("not a tokenizer.json: {e}"),
        })?;
        Self::from_tokenizer(inner)
    }

    /// Writes `tokenizer.json` atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let json = self.inner.to_string(true).map_err(tk_err)?;
        adanav_sim::write_atomic(path, json.as_bytes()).map_err(|e| ModelError::Checkpoint {
            path: path.to_path_buf(),
            problem: e.to_string(),
        })
    }

    /// Vocabulary size V (specials included).
    pub fn vocab_size(&self) -> usize {
        self.vocab_size
    }

    /// Whether `other` maps every word to the same id (so token ids pass between two
    /// networks unchanged: an action model and its reasoner share the reasoning memory).
    pub fn same_vocabulary(&self, other: &VlaTokenizer) -> bool {
        self.vocab_size == other.vocab_size
            && self.special == other.special
            && self.inner.get_vocab(true) == other.inner.get_vocab(true)
    }

    /// The special ids.
    pub fn special(&self) -> &SpecialIds {
        &self.special
    }

    /// Token ids of a text (normalised first; no specials added).
    pub fn encode(&self, text: &str) -> Result<Vec<u32>> {
        let norm = normalize_text(text);
        let enc = self.inner.encode(norm.as_str(), false).map_err(tk_err)?;
        Ok(enc.get_ids().to_vec())
    }

    /// The text of token ids (specials skipped), words joined by single spaces.
    pub fn decode(&self, ids: &[u32]) -> Result<String> {
        self.inner.decode(ids, true).map_err(tk_err)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_unknown_words() {
        let tk = VlaTokenizer::build(["Walk past the red sofa.", "move forward 75 cm"]).unwrap();
        let ids = tk.encode("walk past the red sofa .").unwrap();
        assert_eq!(ids.len(), 6);
        assert_eq!(tk.decode(&ids).unwrap(), "walk past the red sofa .");
        let unk = tk.encode("walk past the purple sofa").unwrap();
        assert_eq!(unk[3], tk.special().unk);
        assert_eq!(tk.special().pad, 0);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("tokenizer.json");
        tk.save(&p).unwrap();
        let back = VlaTokenizer::load(&p).unwrap();
        assert_eq!(
            back.encode("move forward 75 cm").unwrap(),
            tk.encode("move forward 75 cm").unwrap()
        );
        assert_eq!(back.vocab_size(), tk.vocab_size());
        // Deterministic ids: building twice gives the same file.
        let again = VlaTokenizer::build(["move forward 75 cm", "Walk past the red sofa."]).unwrap();
        assert_eq!(
            again.inner.to_string(false).unwrap(),
            tk.inner.to_string(false).unwrap()
        );
    }
}
