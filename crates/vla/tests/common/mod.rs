//! Test helpers of the embedded VLA's tests: a tiny random network over a small corpus, a
//! one-house training set, the embedded model over a network, an episode start.
#![allow(dead_code)]

use adanav::EpisodeStart;
use adanav_model::ParserConfig;
use adanav_vla::checkpoint::init_random;
use adanav_vla::{EmbeddedModel, GenerationConfig, VlaConfig, VlaTokenizer};

pub const CORPUS: &[&str] = &[
    "walk past the red sofa and stop near the blue table .",
    "move forward 25 cm",
    "move forward 50 cm",
    "move forward 75 cm",
    "turn left 15 degrees",
    "turn right 45 degrees",
    "turn left 30 degrees",
    "stop",
    "i am in the kitchen . i see the red sofa on my left .",
    "done 1 of 2 . now : stop near the blue table .",
    "i am off track . the path is behind me . i should turn around .",
];

pub fn tiny(seed: u64) -> adanav_vla::LoadedVla {
    let tok = VlaTokenizer::build(CORPUS.iter().copied()).unwrap();
    init_random(&VlaConfig::tiny(), tok, seed, serde_json::Value::Null).unwrap()
}

/// A generated dataset of `episodes` train episodes in one house.
pub fn train_set(episodes: usize) -> tempfile::TempDir {
    use adanav_sim::dataset::{generate_dataset, DatasetConfig};
    let data = tempfile::tempdir().unwrap();
    let dcfg = DatasetConfig {
        train_episodes: episodes,
        val_seen_episodes: 0,
        val_unseen_episodes: 0,
        train_houses: 1,
        val_unseen_houses: 0,
        ..DatasetConfig::default()
    };
    generate_dataset(&dcfg, data.path(), &|_| {}).unwrap();
    data
}

/// Greedy picking that never ends the text (so several cached decoding steps run).
pub fn never_eos(eos: u32) -> impl FnMut(&[f32]) -> u32 {
    move |l: &[f32]| {
        let mut best = 0usize;
        for (i, &x) in l.iter().enumerate() {
            if i as u32 != eos && x > l[best] {
                best = i;
            }
        }
        if best as u32 == eos {
            best = 4;
        }
        best as u32
    }
}

/// The embedded model over `net` with the default parser and greedy decoding.
pub fn model_of(net: adanav_vla::LoadedVla) -> EmbeddedModel {
    EmbeddedModel::new(net, ParserConfig::default(), GenerationConfig::default()).unwrap()
}

pub fn start(id: &str) -> EpisodeStart {
    EpisodeStart {
        episode_id: id.to_string(),
        instruction: "Walk past the red sofa and stop near the blue table.".to_string(),
        seed: 7,
    }
}
