//! Dataset generation: houses per split, start/goal pairs with R2R-like geodesic lengths,
//! expert rollouts, reference paths and both instruction styles, written as R2R-CE and
//! RxR-CE files (`docs/CONVENTIONS.md`, "File formats"):
//!
//! - `r2r/{split}/{split}.json.gz` (+ `instruction_vocab`) and `r2r/{split}/{split}_gt.json.gz`
//! - `rxr/{split}/{split}_guide.json.gz` and `rxr/{split}/{split}_guide_gt.json.gz`
//!
//! for the splits `train`, `val_seen` (new episodes in the train houses) and `val_unseen`
//! (houses never used in train). Both datasets share the paths (and so the gt files); they
//! differ in their instructions. Work runs on rayon, but every path draws from its own RNG
//! seeded by (seed, split, index), so the files are byte-identical for the same config
//! whatever the thread count.

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::collision::Collider;
use crate::config::AgentConfig;
use crate::env::Env;
use crate::episode::{
    write_episodes, write_gt, Episode, EpisodeFile, EpisodeInfo, Goal, GtEntry, GtFile, Id,
    Instruction, InstructionTokens, InstructionVocab, TimedWord,
};
use crate::error::{Result, SimError};
use crate::follower::{expert_actions, ShortestPathFollower};
use crate::geodesic::GeodesicField;
use crate::house::House;
use crate::housegen::{generate_house, HouseConfig};
use crate::instruction::{self, Style};
use crate::pose::{quaternion_from_heading, Action, Pose};

/// Dataset settings. Every field has a default; `DatasetConfig::default()` with the default
/// seed is "the default dataset".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DatasetConfig {
    /// Root seed (default: 0).
    pub seed: u64,
    /// Train episodes (default: 3000).
    pub train_episodes: usize,
    /// val_seen episodes, in the train houses (default: 1000).
    pub val_seen_episodes: usize,
    /// val_unseen episodes, in their own houses (default: 1000).
    pub val_unseen_episodes: usize,
    /// Houses shared by train and val_seen; episodes are dealt to them round-robin, so each
    /// gets about `train_episodes / train_houses` (default: 60).
    pub train_houses: usize,
    /// Houses of val_unseen (default: 20).
    pub val_unseen_houses: usize,
    /// Instructions (episodes) per path; they share a `trajectory_id` (default: 1; R2R has
    /// about 3).
    pub instructions_per_path: usize,
    /// Shortest geodesic start-goal distance in metres (default: 5.0).
    pub min_geodesic: f64,
    /// Longest geodesic start-goal distance in metres (default: 20.0).
    pub max_geodesic: f64,
    /// Shape of the target-distance draw `min + (max - min) * u^k`, `u ~ U(0, 1)`: larger
    /// `k` favours short paths (default: 2.2, a mean near 9.7 m like R2R's).
    pub length_skew: f64,
    /// Largest spacing of `reference_path` points in metres (default: 1.0).
    pub reference_spacing: f64,
    /// Goal success radius written into `goals[].radius`, metres (default: 3.0).
    pub goal_radius: f64,
    /// House generation.
    pub house: HouseConfig,
    /// Agent; the expert uses its step, turn, radius and sliding.
    pub agent: AgentConfig,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        DatasetConfig {
            seed: 0,
            train_episodes: 3000,
            val_seen_episodes: 1000,
            val_unseen_episodes: 1000,
            train_houses: 60,
            val_unseen_houses: 20,
            instructions_per_path: 1,
            min_geodesic: 5.0,
            max_geodesic: 20.0,
            length_skew: 2.2,
            reference_spacing: 1.0,
            goal_radius: 3.0,
            house: HouseConfig::default(),
            agent: AgentConfig::default(),
        }
    }
}

impl DatasetConfig {
    /// Check ranges; the error names the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &'static str, problem: &str| {
            Err(SimError::Config {
                field,
                problem: problem.to_string(),
            })
        };
        self.house.validate()?;
        self.agent.validate()?;
        if self.train_houses == 0 && (self.train_episodes + self.val_seen_episodes) > 0 {
            return bad(
                "train_houses",
                "must be >= 1 when train or val_seen has episodes",
            );
        }
        if self.val_unseen_houses == 0 && self.val_unseen_episodes > 0 {
            return bad(
                "val_unseen_houses",
                "must be >= 1 when val_unseen has episodes",
            );
        }
        if self.instructions_per_path == 0 {
            return bad("instructions_per_path", "must be >= 1");
        }
        if !(self.min_geodesic > 0.0 && self.min_geodesic < self.max_geodesic) {
            return bad("min_geodesic", "need 0 < min_geodesic < max_geodesic");
        }
        if !(self.length_skew > 0.0 && self.length_skew.is_finite()) {
            return bad("length_skew", "must be > 0");
        }
        if self.reference_spacing.is_nan() || self.reference_spacing < 0.1 {
            return bad("reference_spacing", "must be >= 0.1 m");
        }
        Ok(())
    }
}

/// A split of the dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    /// Training episodes.
    Train,
    /// New episodes in the train houses.
    ValSeen,
    /// Episodes in houses never used in train.
    ValUnseen,
}

impl Split {
    /// All splits in file order.
    pub const ALL: [Split; 3] = [Split::Train, Split::ValSeen, Split::ValUnseen];

    /// The split's name in paths.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::ValSeen => "val_seen",
            Split::ValUnseen => "val_unseen",
        }
    }

    fn tag(self) -> u64 {
        match self {
            Split::Train => 1,
            Split::ValSeen => 2,
            Split::ValUnseen => 3,
        }
    }
}

/// Statistics of one generated split.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SplitSummary {
    /// Split name.
    pub split: String,
    /// Episodes.
    pub episodes: usize,
    /// Distinct houses.
    pub houses: usize,
    /// Mean start-goal geodesic distance, metres.
    pub mean_geodesic: f64,
    /// Mean expert actions (STOP included).
    pub mean_actions: f64,
    /// Mean expert forward steps.
    pub mean_forward_steps: f64,
    /// Mean R2R-style instruction length in words.
    pub mean_r2r_words: f64,
    /// Mean RxR-style instruction length in words.
    pub mean_rxr_words: f64,
    /// Expert forward moves that collided, per episode.
    pub mean_collisions: f64,
}

/// What [`generate_dataset`] wrote.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DatasetSummary {
    /// Per split.
    pub splits: Vec<SplitSummary>,
    /// R2R vocabulary size.
    pub vocab_size: usize,
}

/// Progress report: `done` of `total` episodes generated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Progress {
    /// Episodes generated so far.
    pub done: usize,
    /// Episodes in all splits.
    pub total: usize,
}

fn mix(seed: u64, tag: u64, index: u64) -> u64 {
    use crate::hash::splitmix64;
    splitmix64(splitmix64(splitmix64(seed) ^ tag) ^ index)
}

/// House seeds of the train houses (shared with val_seen) and the val_unseen houses; the
/// two sets are disjoint.
pub fn house_seeds(cfg: &DatasetConfig) -> (Vec<u64>, Vec<u64>) {
    // House seeds stay below 2^53 so they survive JSON readers that use doubles.
    let mask = (1u64 << 53) - 1;
    let train: Vec<u64> = (0..cfg.train_houses as u64)
        .map(|i| mix(cfg.seed, 0x0074_7261_696e, i) & mask)
        .collect();
    let mut unseen = Vec::new();
    let mut i = 0u64;
    while unseen.len() < cfg.val_unseen_houses {
        let s = mix(cfg.seed, 0x756e_7365_656e, i) & mask;
        if !train.contains(&s) && !unseen.contains(&s) {
            unseen.push(s);
        }
        i += 1;
    }
    (train, unseen)
}

/// One path with its expert rollout and instructions.
struct PathData {
    house: Arc<House>,
    start: Pose,
    goal: [f64; 3],
    geodesic: f64,
    reference: Vec<[f64; 3]>,
    gt: GtEntry,
    collisions: usize,
    /// Per instruction variant: (R2R, RxR).
    instructions: Vec<(instruction::Generated, instruction::Generated)>,
    annotator: u64,
}

/// A random point of a random room (area-weighted) with at least `clear` metres of
/// clearance around the agent's disc.
fn random_free_point(
    rng: &mut ChaCha8Rng,
    house: &House,
    col: &Collider,
    clear: f64,
) -> Option<[f64; 2]> {
    let areas: Vec<f64> = house
        .rooms
        .iter()
        .map(|r| r.rect.size()[0] * r.rect.size()[1])
        .collect();
    let total: f64 = areas.iter().sum();
    for _ in 0..50 {
        let mut u = rng.random_range(0.0..total);
        let mut room = &house.rooms[0];
        for (r, a) in house.rooms.iter().zip(&areas) {
            room = r;
            if u < *a {
                break;
            }
            u -= a;
        }
        let m = col.radius() + clear;
        let (lo, hi) = (room.rect.min, room.rect.max);
        if hi[0] - lo[0] <= 2.0 * m || hi[1] - lo[1] <= 2.0 * m {
            continue;
        }
        let p = [
            rng.random_range(lo[0] + m..hi[0] - m),
            rng.random_range(lo[1] + m..hi[1] - m),
        ];
        if col.clearance(p) >= m {
            return Some(p);
        }
    }
    None
}

fn make_path(
    cfg: &DatasetConfig,
    split: Split,
    index: usize,
    house: &Arc<House>,
    col: &Collider,
) -> Result<PathData> {
    let mut rng = ChaCha8Rng::seed_from_u64(mix(cfg.seed, split.tag(), index as u64));
    let a = cfg.agent;
    let fail = |problem: String| SimError::Generation {
        scene_id: house.scene_id(),
        split: split.name().to_string(),
        index,
        problem,
    };
    for _attempt in 0..30 {
        let Some(g) = random_free_point(&mut rng, house, col, 0.15) else {
            continue;
        };
        let goal = [g[0], 0.0, g[1]];
        let field = Arc::new(GeodesicField::new(house, goal, a.radius));
        let u: f64 = rng.random();
        let target =
            cfg.min_geodesic + (cfg.max_geodesic - cfg.min_geodesic) * u.powf(cfg.length_skew);
        let mut best: Option<([f64; 2], f64)> = None;
        for _ in 0..80 {
            let Some(s) = random_free_point(&mut rng, house, col, 0.05) else {
                continue;
            };
            let d = field.distance([s[0], 0.0, s[1]]);
            if d.is_finite()
                && d >= cfg.min_geodesic
                && d <= cfg.max_geodesic
                && best.is_none_or(|b| (d - target).abs() < (b.1 - target).abs())
            {
                best = Some((s, d));
            }
        }
        let Some((s, geodesic)) = best else { continue };
        let heading = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        // Through the quaternion written to the file, so replaying the file reproduces the
        // expert's actions bit for bit.
        let start = Pose::from_quaternion([s[0], 0.0, s[1]], quaternion_from_heading(heading));
        let mut env = Env::new(house.clone(), a, start)?;
        let mut follower = ShortestPathFollower::new(field.clone(), a.turn_angle(), a.forward_step);
        let roll = expert_actions(&mut env, &mut follower)?;
        if !roll.reached || roll.actions.last() != Some(&Action::Stop) {
            continue;
        }
        let corners = field.shortest_path(start.position);
        if corners.len() < 2 {
            continue;
        }
        let (reference, is_corner) =
            instruction::reference_path(house, &corners, cfg.reference_spacing);
        let Some(facts) = instruction::analyze(house, col, &reference, &is_corner, start.heading)
        else {
            continue;
        };
        let instructions = (0..cfg.instructions_per_path)
            .map(|_| {
                let r2r = instruction::generate(Style::R2r, house, &facts, &mut rng);
                let rxr = instruction::generate(Style::Rxr, house, &facts, &mut rng);
                (r2r, rxr)
            })
            .collect();
        let gt = GtEntry {
            forward_steps: roll.forward_steps(),
            actions: roll.actions.iter().map(|a| a.id()).collect(),
            locations: roll.locations.clone(),
        };
        return Ok(PathData {
            house: house.clone(),
            start,
            goal,
            geodesic,
            reference,
            gt,
            collisions: roll.collisions,
            instructions,
            annotator: rng.random_range(0..40),
        });
    }
    Err(fail(format!(
        "no start/goal pair with a geodesic distance in [{}, {}] m that the expert can follow \
         after 30 tries; widen the range or enlarge houses (`house.room_area`)",
        cfg.min_geodesic, cfg.max_geodesic
    )))
}

fn timed(text: &str) -> Vec<TimedWord> {
    // Synthetic speech timing: 0.35 s per word, a 0.3 s pause after a sentence.
    let mut t = 0.0;
    text.split_whitespace()
        .map(|w| {
            let start = t;
            t += 0.35;
            let end = t;
            if w.ends_with('.') {
                t += 0.3;
            }
            TimedWord {
                word: w.trim_end_matches(['.', ',']).to_lowercase(),
                start_time: Some((start * 100.0f64).round() / 100.0),
                end_time: Some((end * 100.0f64).round() / 100.0),
            }
        })
        .collect()
}

fn words(text: &str) -> usize {
    text.split_whitespace().count()
}

/// Generate the dataset into `out` (see the module doc for the layout). `progress` is called
/// from worker threads as episodes finish.
pub fn generate_dataset(
    cfg: &DatasetConfig,
    out: &Path,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<DatasetSummary> {
    cfg.validate()?;
    let (train_seeds, unseen_seeds) = house_seeds(cfg);
    let build = |seeds: &[u64]| -> Vec<(Arc<House>, Collider)> {
        seeds
            .par_iter()
            .map(|&s| {
                let h = Arc::new(generate_house(s, &cfg.house));
                let c = Collider::new(&h, cfg.agent.radius);
                (h, c)
            })
            .collect()
    };
    let train_houses = build(&train_seeds);
    let unseen_houses = build(&unseen_seeds);
    let k = cfg.instructions_per_path;
    let sizes = [
        cfg.train_episodes,
        cfg.val_seen_episodes,
        cfg.val_unseen_episodes,
    ];
    let total: usize = sizes.iter().sum();
    let done = AtomicUsize::new(0);
    let mut per_split: Vec<Vec<PathData>> = Vec::new();
    for (split, &n) in Split::ALL.iter().zip(&sizes) {
        let houses = if *split == Split::ValUnseen {
            &unseen_houses
        } else {
            &train_houses
        };
        let n_paths = n.div_ceil(k);
        let paths: Result<Vec<PathData>> = (0..n_paths)
            .into_par_iter()
            .map(|i| {
                let (h, c) = &houses[i % houses.len()];
                let p = make_path(cfg, *split, i, h, c)?;
                let d = done.fetch_add(k, Ordering::Relaxed) + k;
                progress(Progress {
                    done: d.min(total),
                    total,
                });
                Ok(p)
            })
            .collect();
        per_split.push(paths?);
    }
    // One vocabulary over every R2R-style instruction, written into each split's file.
    let mut vocab: Vec<String> = per_split
        .iter()
        .flatten()
        .flat_map(|p| {
            p.instructions
                .iter()
                .flat_map(|(r, _)| instruction::tokenize(&r.text))
        })
        .collect();
    vocab.sort();
    vocab.dedup();
    let mut word_list = vec![
        "<PAD>".to_string(),
        "<UNK>".to_string(),
        "<EOS>".to_string(),
    ];
    word_list.extend(vocab);
    let index: std::collections::HashMap<&str, u64> = word_list
        .iter()
        .enumerate()
        .map(|(i, w)| (w.as_str(), i as u64))
        .collect();
    let mut summary = DatasetSummary {
        splits: Vec::new(),
        vocab_size: word_list.len(),
    };
    let mut next_id = 1u64;
    let mut next_traj = 1u64;
    for ((split, &n), paths) in Split::ALL.iter().zip(&sizes).zip(&per_split) {
        let mut r2r = Vec::new();
        let mut rxr = Vec::new();
        let mut gt = GtFile::new();
        let mut st = SplitSummary {
            split: split.name().to_string(),
            ..Default::default()
        };
        let mut seen_houses = std::collections::BTreeSet::new();
        'paths: for p in paths {
            let traj = next_traj;
            next_traj += 1;
            for (r, x) in &p.instructions {
                if r2r.len() >= n {
                    break 'paths;
                }
                let id = Id(next_id.to_string());
                next_id += 1;
                let base = Episode {
                    episode_id: id.clone(),
                    trajectory_id: Id(traj.to_string()),
                    scene_id: p.house.scene_id(),
                    start_position: p.start.position,
                    start_rotation: p.start.quaternion(),
                    info: EpisodeInfo {
                        geodesic_distance: Some(p.geodesic),
                    },
                    goals: vec![Goal {
                        position: p.goal,
                        radius: Some(cfg.goal_radius),
                    }],
                    instruction: Instruction::default(),
                    reference_path: p.reference.clone(),
                    start_room: None,
                    shortest_paths: None,
                    alignment: None,
                };
                let tokens: Vec<u64> = instruction::tokenize(&r.text)
                    .iter()
                    .map(|t| index.get(t.as_str()).copied().unwrap_or(1))
                    .collect();
                let mut e = base.clone();
                e.instruction = Instruction {
                    instruction_text: r.text.clone(),
                    instruction_tokens: InstructionTokens::Ids(tokens),
                    ..Default::default()
                };
                e.alignment = Some(r.alignment.clone());
                r2r.push(e);
                let mut e = base;
                e.instruction = Instruction {
                    instruction_text: x.text.clone(),
                    instruction_tokens: InstructionTokens::Words(instruction::tokenize(&x.text)),
                    instruction_id: Some(id.clone()),
                    language: Some("en-US".to_string()),
                    annotator_id: Some(Id(p.annotator.to_string())),
                    edit_distance: Some(0.0),
                    timed_instruction: Some(timed(&x.text)),
                };
                e.alignment = Some(x.alignment.clone());
                rxr.push(e);
                gt.insert(id.0.clone(), p.gt.clone());
                seen_houses.insert(p.house.seed);
                st.episodes += 1;
                st.mean_geodesic += p.geodesic;
                st.mean_actions += p.gt.actions.len() as f64;
                st.mean_forward_steps += p.gt.forward_steps as f64;
                st.mean_r2r_words += words(&r.text) as f64;
                st.mean_rxr_words += words(&x.text) as f64;
                st.mean_collisions += p.collisions as f64;
            }
        }
        let m = st.episodes.max(1) as f64;
        st.houses = seen_houses.len();
        st.mean_geodesic /= m;
        st.mean_actions /= m;
        st.mean_forward_steps /= m;
        st.mean_r2r_words /= m;
        st.mean_rxr_words /= m;
        st.mean_collisions /= m;
        let s = split.name();
        write_episodes(
            &out.join("r2r").join(s).join(format!("{s}.json.gz")),
            &EpisodeFile {
                episodes: r2r,
                instruction_vocab: Some(InstructionVocab {
                    word_list: word_list.clone(),
                }),
            },
        )?;
        write_gt(
            &out.join("r2r").join(s).join(format!("{s}_gt.json.gz")),
            &gt,
        )?;
        write_episodes(
            &out.join("rxr").join(s).join(format!("{s}_guide.json.gz")),
            &EpisodeFile {
                episodes: rxr,
                instruction_vocab: None,
            },
        )?;
        write_gt(
            &out.join("rxr")
                .join(s)
                .join(format!("{s}_guide_gt.json.gz")),
            &gt,
        )?;
        summary.splits.push(st);
    }
    Ok(summary)
}
