//! Diagnostic: how often the embedded model's generated reasoning agrees with the oracle
//! text it was trained to imitate, at the poses where it reasoned during an evaluation.
//!
//! For every step of a `records.jsonl` that carries a reasoning text, the oracle of that
//! mode is rebuilt at the decision's pose (the previous step's pose, or the episode start)
//! from ground truth, exactly as pretraining builds its targets, and compared field by field:
//! description: the room sentence; summary: the "done k of n" count (its k also split by
//! whether the pose is on or off the reference path), the active clause, and whether it
//! names the last (stop) clause where the oracle does (within 3 m of the goal);
//! error correction: on / off track, and the recovery move when both say off track. Texts
//! that say something the oracle would never say at that pose are why reasoning can hurt.
//!
//! `cargo run --release -p adanav-model --example reasoning_accuracy -- <records.jsonl> [episodes.json.gz]`
//! (default episodes: the default dataset's R2R val_unseen split).

use std::collections::{HashMap, HashSet};
use std::error::Error;
use std::path::PathBuf;

use adanav_eval::ReasoningMode;
use adanav_run::read_records;
use adanav_sim::config::AgentConfig;
use adanav_sim::housegen::HouseConfig;
use adanav_sim::Pose;
use adanav_vla::oracle::{
    distance_to_path, episode_clauses, oracle_texts, progress_index, Clause, OracleInput,
};
use adanav_vla::trajectory::{desired_heading, RolloutSource, TrajectoryConfig};

/// Counts of agreement for one compared field.
#[derive(Default)]
struct Tally {
    agree: usize,
    total: usize,
}

impl Tally {
    fn add(&mut self, same: bool) {
        self.agree += same as usize;
        self.total += 1;
    }
    fn show(&self, name: &str) {
        let pct = 100.0 * self.agree as f64 / self.total.max(1) as f64;
        println!(
            "{name:<46} {:>6} / {:<6} {pct:5.1} %",
            self.agree, self.total
        );
    }
}

/// Index of the clause sharing the most words with `text` (Jaccard), ties to the first.
fn nearest_clause(text: &str, clauses: &[Clause]) -> Option<usize> {
    let words: HashSet<&str> = text.split(' ').collect();
    clauses
        .iter()
        .map(|c| {
            let cw: HashSet<&str> = c.text.split(' ').collect();
            let inter = words.intersection(&cw).count() as f64;
            inter / words.union(&cw).count().max(1) as f64
        })
        .enumerate()
        .fold(None, |best: Option<(usize, f64)>, (i, j)| match best {
            Some((_, bj)) if bj >= j => best,
            _ => Some((i, j)),
        })
        .map(|(i, _)| i)
}

/// The sentence of `text` that starts with `prefix` (up to its `.`), if any.
fn sentence<'a>(text: &'a str, prefix: &str) -> Option<&'a str> {
    let at = text.find(prefix)?;
    let rest = &text[at..];
    Some(rest.split(" .").next().unwrap_or(rest).trim())
}

/// The k of a summary's "done k of n".
fn k_of_done(text: &str) -> Option<&str> {
    sentence(text, "done ").and_then(|d| d.split(' ').nth(1))
}

fn main() -> Result<(), Box<dyn Error>> {
    let mut args = std::env::args().skip(1);
    let records_path = PathBuf::from(
        args.next()
            .ok_or("usage: reasoning_accuracy <records.jsonl> [episodes.json.gz]")?,
    );
    let episodes_path = PathBuf::from(
        args.next()
            .unwrap_or_else(|| "data/default/r2r/val_unseen/val_unseen.json.gz".into()),
    );
    let records = read_records(&records_path)?;
    let file = adanav_sim::read_episodes(&episodes_path)?;
    let wanted: HashSet<&str> = records.iter().map(|r| r.episode_id.as_str()).collect();
    let episodes: Vec<_> = file
        .episodes
        .into_iter()
        .filter(|e| wanted.contains(e.episode_id.0.as_str()))
        .collect();
    let index: HashMap<String, usize> = episodes
        .iter()
        .enumerate()
        .map(|(i, e)| (e.episode_id.0.clone(), i))
        .collect();
    let source = RolloutSource::new(episodes, AgentConfig::default(), &HouseConfig::default())?;
    let tcfg = TrajectoryConfig::default();

    let mut room = Tally::default();
    let mut done_count = Tally::default();
    let mut clause = Tally::default();
    let mut clause_index = Tally::default();
    let mut done_k = Tally::default();
    let mut done_k_near = Tally::default();
    // The k by where the agent is: within the oracle's off-track distance of the reference
    // path or beyond it (states that expert-perturbed training data rarely shows).
    let mut done_k_on_path = Tally::default();
    let mut done_k_off_path = Tally::default();
    let mut stop_when_near = Tally::default();
    let mut stop_when_far = Tally::default();
    let mut track = Tally::default();
    let mut says_off_when_on = Tally::default();
    let mut says_on_when_off = Tally::default();
    let mut recovery = Tally::default();
    // Signed error of the summary's k (said minus oracle), and how often a summary's k is
    // below the episode's previous summary's k (progress never goes back on the path).
    let mut k_error: std::collections::BTreeMap<i64, usize> = Default::default();
    let mut k_went_back = Tally::default();
    let mut calls = 0usize;
    for rec in &records {
        let mut last_said: Option<i64> = None;
        let Some(&i) = index.get(&rec.episode_id) else {
            return Err(format!(
                "episode {} of {} is not in {}",
                rec.episode_id,
                records_path.display(),
                episodes_path.display()
            )
            .into());
        };
        let (task, renderer) = source.task(i)?;
        let follower = task.follower();
        let clauses = episode_clauses(&task.episode)?;
        let mut pose = task.start();
        let mut progress = 0;
        for step in &rec.steps {
            progress = progress_index(&task.episode, pose.position, progress);
            if let (Some(mode), Some(text)) = (step.mode, step.reasoning_text.as_deref()) {
                calls += 1;
                let frame = renderer.render_full(&pose, &tcfg.oracle_camera)?;
                let input = OracleInput {
                    house: &task.house,
                    episode: &task.episode,
                    pose,
                    frame: &frame,
                    desired_heading: desired_heading(follower.field(), &pose),
                    distance_to_goal: task.distance_from(pose.position),
                    progress_index: progress,
                };
                let oracle = oracle_texts(&input, &tcfg.oracle);
                let want = oracle.get(mode);
                if std::env::var_os("SHOW").is_some() && calls <= 40 {
                    println!("{mode:?}\n  model : {text}\n  oracle: {want}");
                }
                match mode {
                    ReasoningMode::Description => {
                        room.add(sentence(text, "i am") == sentence(want, "i am"));
                    }
                    ReasoningMode::Summary => {
                        done_count.add(sentence(text, "done") == sentence(want, "done"));
                        clause.add(sentence(text, "now :") == sentence(want, "now :"));
                        let said =
                            sentence(text, "now :").and_then(|c| nearest_clause(c, &clauses));
                        let truth =
                            sentence(want, "now :").and_then(|c| nearest_clause(c, &clauses));
                        clause_index.add(said.is_some() && said == truth);
                        let (said_k, want_k) = (k_of_done(text), k_of_done(want));
                        let k_right = said_k.is_some() && said_k == want_k;
                        done_k.add(k_right);
                        if distance_to_path(&task.episode, pose.position)
                            <= tcfg.oracle.off_track_distance
                        {
                            done_k_on_path.add(k_right);
                        } else {
                            done_k_off_path.add(k_right);
                        }
                        let num = |k: Option<&str>| k.and_then(|k| k.parse::<i64>().ok());
                        if let (Some(a), Some(b)) = (num(said_k), num(want_k)) {
                            *k_error.entry((a - b).clamp(-3, 3)).or_insert(0) += 1;
                        }
                        if let Some(a) = num(said_k) {
                            if let Some(prev) = last_said {
                                k_went_back.add(a < prev);
                            }
                            last_said = Some(a);
                        }
                        done_k_near.add(matches!(
                            (num(said_k), num(want_k)),
                            (Some(a), Some(b)) if (a - b).abs() <= 1
                        ));
                        // The oracle names the last (stop) clause only near the goal.
                        let last = clauses.len().checked_sub(1);
                        let says_stop = said.is_some() && said == last;
                        if truth.is_some() && truth == last {
                            stop_when_near.add(says_stop);
                        } else {
                            stop_when_far.add(says_stop);
                        }
                    }
                    ReasoningMode::ErrorCorrection => {
                        let off = text.contains("off track");
                        let want_off = want.contains("off track");
                        track.add(off == want_off);
                        if want_off {
                            says_on_when_off.add(!off);
                        } else {
                            says_off_when_on.add(off);
                        }
                        if off && want_off {
                            recovery.add(sentence(text, "i should") == sentence(want, "i should"));
                        }
                    }
                    ReasoningMode::Generic => {
                        clause.add(sentence(text, "now :") == sentence(want, "now :"));
                    }
                }
            }
            pose = Pose {
                position: step.position,
                heading: step.heading,
            };
        }
    }
    println!(
        "{} reasoning calls in {} episodes of {}",
        calls,
        records.len(),
        records_path.display()
    );
    room.show("description: room sentence equals the oracle's");
    done_count.show("summary: 'done k of n' equals the oracle's");
    clause.show("summary / generic: active clause equals");
    clause_index.show("summary: names the active clause (word overlap)");
    done_k.show("summary: the k of 'done k' equals the oracle's");
    done_k_near.show("  within one of the oracle's");
    done_k_on_path.show("  equals, on the reference path");
    done_k_off_path.show("  equals, off the reference path");
    k_went_back.show("  below the episode's previous summary's k");
    let signed: usize = k_error.values().sum();
    for (e, n) in &k_error {
        let pct = 100.0 * *n as f64 / signed.max(1) as f64;
        println!(
            "  said k - oracle k = {e:>2}{} {n:>6} {pct:5.1} %",
            if e.abs() == 3 { "+" } else { " " }
        );
    }
    stop_when_near.show("  names the stop clause where the oracle does");
    stop_when_far.show("  names the stop clause where the oracle does not");
    track.show("error correction: on/off track agrees");
    says_off_when_on.show("  says off track where the oracle says on");
    says_on_when_off.show("  says on track where the oracle says off");
    recovery.show("  both off track: same recovery move");
    Ok(())
}
