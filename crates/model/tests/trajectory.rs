//! Expert rollouts and oracle texts of the embedded model's training data on a tiny
//! generated dataset: noise-0 rollouts succeed with executed == label, macro texts parse back
//! to their primitives, oracle texts are in the tokenizer's format and track progress,
//! perturbed rollouts go off track, and rollouts are deterministic.

use std::sync::OnceLock;

use adanav_model::embedded::oracle::{episode_clauses, normalize_text};
use adanav_model::embedded::trajectory::{
    desired_heading, macro_text, rollout, rollouts, RolloutSource, Trajectory, TrajectoryConfig,
};
use adanav_model::parse::{parse_action, ParserConfig};
use adanav_sim::config::AgentConfig;
use adanav_sim::dataset::{generate_dataset, DatasetConfig};
use adanav_sim::env::wrap_angle;
use adanav_sim::housegen::HouseConfig;
use adanav_sim::Action;

const EPISODES: usize = 4;

/// A tiny dataset (one house, a few train episodes), generated once per test binary.
fn source() -> &'static RolloutSource {
    static SOURCE: OnceLock<RolloutSource> = OnceLock::new();
    SOURCE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let dcfg = DatasetConfig {
            train_episodes: EPISODES,
            val_seen_episodes: 0,
            val_unseen_episodes: 0,
            train_houses: 1,
            val_unseen_houses: 0,
            ..DatasetConfig::default()
        };
        generate_dataset(&dcfg, dir.path(), &|_| {}).unwrap();
        let file = adanav_sim::read_episodes(&dir.path().join("r2r/train/train.json.gz")).unwrap();
        assert_eq!(file.episodes.len(), EPISODES);
        RolloutSource::new(file.episodes, dcfg.agent, &dcfg.house).unwrap()
    })
}

fn cfg(noise: f64) -> TrajectoryConfig {
    TrajectoryConfig {
        noise_levels: vec![noise],
        ..TrajectoryConfig::default()
    }
}

fn run(index: usize, cfg: &TrajectoryConfig, seed: u64) -> Trajectory {
    let (mut task, renderer) = source().task(index).unwrap();
    rollout(&mut task, &renderer, cfg, index, seed).unwrap()
}

fn well_formed(text: &str) -> bool {
    !text.is_empty()
        && text.split(' ').all(|t| {
            !t.is_empty()
                && (matches!(t, "." | "," | ":")
                    || t.chars()
                        .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit()))
        })
}

fn done_count(summary: &str) -> usize {
    let mut w = summary.split(' ');
    assert_eq!(w.next(), Some("done"), "{summary}");
    w.next().unwrap().parse().unwrap()
}

#[test]
fn noise_free_rollouts_follow_the_expert_to_the_goal() {
    let src = source();
    for i in 0..EPISODES {
        let t = run(i, &cfg(0.0), 1);
        assert!(t.success, "episode {} did not succeed", t.episode_id);
        assert!(t.decisions.len() > 1);
        assert_eq!(t.decisions.last().unwrap().action_text, "stop");
        let (task, _) = src.task(i).unwrap();
        let clauses = episode_clauses(&task.episode).unwrap();
        let mut prev_done = 0;
        for d in &t.decisions {
            assert_eq!(d.executed_text, d.action_text);
            for mode in adanav_eval::ReasoningMode::ALL {
                let text = d.oracle.get(mode);
                assert!(well_formed(text), "{mode:?}: {text:?}");
            }
            let done = done_count(&d.oracle.summary);
            assert!(done >= prev_done, "{} after {prev_done}", d.oracle.summary);
            prev_done = done;
            // The description names the room of the pose it was made at.
            let p = t.poses[d.pose_index].position;
            let room = match task.house.room_at([p[0], p[2]]) {
                Some(r) => format!("i am in the {} .", r.kind.name()),
                None => "i am in a doorway .".to_string(),
            };
            assert!(
                d.oracle.description.starts_with(&room),
                "{}",
                d.oracle.description
            );
            assert!(d.oracle.generic.starts_with(&room));
        }
        // The final decision (stop near the goal) is about the last clause.
        let last = t.decisions.last().unwrap();
        let n = clauses.len();
        let expected = format!("done {} of {n} . now : {} .", n - 1, clauses[n - 1].text);
        assert_eq!(last.oracle.summary, expected);
        // Poses: reset pose plus one per primitive executed.
        let primitives: usize = t
            .decisions
            .iter()
            .map(|d| {
                parse_action(&d.executed_text, &ParserConfig::default())
                    .actions
                    .len()
            })
            .sum();
        assert_eq!(t.poses.len(), primitives + 1);
        // Dense labels: one per pose; at a decision pose the expert's first primitive, and
        // in a noise-free rollout every primitive executed is the label of the pose it left.
        assert_eq!(t.pose_labels.len(), t.poses.len());
        for d in &t.decisions {
            let first = parse_action(&d.action_text, &ParserConfig::default()).actions[0];
            assert_eq!(
                t.pose_labels[d.pose_index],
                Some(first),
                "{}",
                d.action_text
            );
        }
        let labelled = t.pose_labels.iter().filter(|l| l.is_some()).count();
        assert_eq!(labelled, primitives, "every pose but the final one");
        assert_eq!(
            t.instruction,
            normalize_text(&task.episode.instruction.instruction_text)
        );
    }
}

#[test]
fn desired_heading_agrees_with_the_experts_turns() {
    let (mut agree, mut turns) = (0, 0);
    for i in 0..EPISODES {
        let t = run(i, &cfg(0.0), 1);
        let (task, _) = source().task(i).unwrap();
        for d in &t.decisions {
            let left = d.action_text.starts_with("turn left");
            if !(left || d.action_text.starts_with("turn right")) {
                continue;
            }
            let pose = t.poses[d.pose_index];
            let e = wrap_angle(desired_heading(&task.fields[0], &pose) - pose.heading);
            turns += 1;
            agree += usize::from((e > 0.0) == left);
        }
    }
    assert!(turns > 0);
    assert!(agree * 10 >= turns * 9, "{agree} of {turns} turns agree");
}

#[test]
fn macro_texts_round_trip_through_the_navila_parser() {
    let mut macros = vec![vec![Action::Stop]];
    for a in [Action::MoveForward, Action::TurnLeft, Action::TurnRight] {
        for n in 1..=3 {
            macros.push(vec![a; n]);
        }
    }
    for m in macros {
        let text = macro_text(&m);
        let out = parse_action(&text, &ParserConfig::default());
        assert!(!out.failed, "{text}");
        assert_eq!(out.actions, m, "{text}");
    }
}

#[test]
fn perturbed_rollouts_go_off_track_and_diverge_from_the_label() {
    let ts: Vec<Trajectory> = (0..EPISODES).map(|i| run(i, &cfg(0.3), 5)).collect();
    let decisions = || ts.iter().flat_map(|t| &t.decisions);
    assert!(decisions().any(|d| d.executed_text != d.action_text));
    assert!(decisions().any(|d| d.oracle.error_correction.starts_with("i am off track")));
    assert!(decisions().any(|d| d.oracle.error_correction == "i am on track ."));
    for d in decisions() {
        assert!(well_formed(&d.oracle.error_correction));
        if d.executed_text != d.action_text {
            assert_ne!(d.executed_text, "stop", "a perturbation never stops");
        }
    }
}

#[test]
fn rollouts_are_deterministic_and_in_index_order() {
    let src = source();
    let cfg = TrajectoryConfig::default();
    let indices = [2, 0, 1];
    let a = rollouts(src, &indices, &cfg, 9, &|_| {}).unwrap();
    let b = rollouts(src, &indices, &cfg, 9, &|_| {}).unwrap();
    assert_eq!(a, b);
    assert_eq!(
        a.iter().map(|t| t.episode_index).collect::<Vec<_>>(),
        indices
    );
    assert_eq!(a[1], run(0, &cfg, 9));
    let c = rollouts(src, &indices, &cfg, 10, &|_| {}).unwrap();
    assert_ne!(a, c, "another seed gives other perturbations");
}

#[test]
fn bad_index_and_config_are_errors_naming_the_episode() {
    let src = source();
    assert!(src.task(EPISODES).is_err());
    let (mut task, renderer) = src.task(0).unwrap();
    let bad = TrajectoryConfig {
        noise_levels: vec![1.5],
        ..TrajectoryConfig::default()
    };
    let e = rollout(&mut task, &renderer, &bad, 0, 0)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&task.episode.episode_id.0) && e.contains("noise_levels"),
        "{e}"
    );
    let unknown = {
        let mut ep = task.episode.clone();
        ep.scene_id = "mp3d/x/x.glb".into();
        ep
    };
    let e = RolloutSource::new(
        vec![unknown],
        AgentConfig::default(),
        &HouseConfig::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains(&task.episode.episode_id.0), "{e}");
}
