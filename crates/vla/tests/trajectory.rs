//! Expert rollouts and oracle texts of the embedded model's training data on a tiny
//! generated dataset: noise-0 rollouts succeed with executed == label, macro texts parse back
//! to their primitives, oracle texts are in the tokenizer's format and track progress,
//! perturbed rollouts go off track, rollouts are deterministic, and a DAgger learner's
//! macros are executed (labels staying the expert's) except where the stop rules overrule.

use std::sync::OnceLock;

use adanav_model::parse::{parse_action, ParserConfig};
use adanav_model::RgbFrame;
use adanav_sim::config::AgentConfig;
use adanav_sim::dataset::{generate_dataset, DatasetConfig};
use adanav_sim::env::wrap_angle;
use adanav_sim::housegen::HouseConfig;
use adanav_sim::render::Camera;
use adanav_sim::Action;
use adanav_vla::oracle::{episode_clauses, normalize_text};
use adanav_vla::trajectory::{
    desired_heading, macro_text, rollout, rollouts, Executor, PolicyEpisode, RolloutPolicy,
    RolloutSource, Trajectory, TrajectoryConfig,
};
use std::sync::atomic::{AtomicUsize, Ordering};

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
    rollout(&mut task, &renderer, cfg, index, seed, None).unwrap()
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
    let a = rollouts(src, &indices, &cfg, 9, None, &|_| {}).unwrap();
    let b = rollouts(src, &indices, &cfg, 9, None, &|_| {}).unwrap();
    assert_eq!(a, b);
    assert_eq!(
        a.iter().map(|t| t.episode_index).collect::<Vec<_>>(),
        indices
    );
    assert_eq!(a[1], run(0, &cfg, 9));
    let c = rollouts(src, &indices, &cfg, 10, None, &|_| {}).unwrap();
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
    let e = rollout(&mut task, &renderer, &bad, 0, 0, None)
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

/// A learner that always proposes the same macro and counts what it is shown.
struct Fixed {
    proposal: Vec<Action>,
    decides: AtomicUsize,
    observes: AtomicUsize,
}

struct FixedRun<'a>(&'a Fixed);

impl PolicyEpisode for FixedRun<'_> {
    fn observe(&mut self, frame: &RgbFrame) -> adanav_model::Result<()> {
        assert_eq!((frame.width, frame.height), (32, 24));
        self.0.observes.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }
    fn decide(&mut self, frame: &RgbFrame) -> adanav_model::Result<Vec<Action>> {
        assert_eq!(frame.rgb.len(), 32 * 24 * 3);
        self.0.decides.fetch_add(1, Ordering::Relaxed);
        Ok(self.0.proposal.clone())
    }
}

impl RolloutPolicy for Fixed {
    fn camera(&self) -> Camera {
        Camera::with_size(32, 24)
    }
    fn start(
        &self,
        _episode_id: &str,
        _instruction: &str,
        _seed: u64,
    ) -> adanav_model::Result<Box<dyn PolicyEpisode + '_>> {
        Ok(Box::new(FixedRun(self)))
    }
}

fn fixed(proposal: Vec<Action>) -> Fixed {
    Fixed {
        proposal,
        decides: AtomicUsize::new(0),
        observes: AtomicUsize::new(0),
    }
}

fn run_with(index: usize, cfg: &TrajectoryConfig, policy: &dyn RolloutPolicy) -> Trajectory {
    let (mut task, renderer) = source().task(index).unwrap();
    rollout(&mut task, &renderer, cfg, index, 3, Some(policy)).unwrap()
}

#[test]
fn the_learners_macros_are_executed_and_labelled_by_the_expert() {
    let cfg = TrajectoryConfig {
        noise_levels: vec![0.0],
        policy_levels: vec![1.0],
        max_decisions: 30,
        ..TrajectoryConfig::default()
    };
    let learner = fixed(vec![Action::TurnLeft; 5]);
    let t = run_with(0, &cfg, &learner);
    assert_eq!(t.policy_share, 1.0);
    assert_eq!(learner.decides.load(Ordering::Relaxed), t.decisions.len());
    let mut observed = 0;
    for d in &t.decisions {
        if d.action_text == "stop" {
            // The expert's stop is executed (the episode ends at a goal pose).
            assert_eq!(
                (d.executor, d.executed_text.as_str()),
                (Executor::Expert, "stop")
            );
        } else {
            // A 5-turn queue is cut to one macro of at most 3.
            assert_eq!(d.executor, Executor::Policy);
            assert_eq!(d.executed_text, "turn left 45 degrees");
            observed += 2;
        }
        let label = parse_action(&d.action_text, &ParserConfig::default());
        assert!(
            !label.failed,
            "label {:?} is the expert's text",
            d.action_text
        );
    }
    // Turning in place never ends an episode: the learner ran the whole 30 decisions,
    // seeing the two poses inside each of its macros.
    assert_eq!(t.decisions.len(), 30);
    assert_eq!(learner.observes.load(Ordering::Relaxed), observed);
    assert!(t.decisions.iter().all(|d| d.action_text != "stop"));
    assert!(!t.success);
    // Labels are the expert's replanned macro from the learner's pose: it turns back right
    // at least once after being spun left.
    assert!(t
        .decisions
        .iter()
        .any(|d| d.action_text.starts_with("turn right")));
}

#[test]
fn a_learner_that_only_stops_is_overruled_everywhere() {
    let cfg = TrajectoryConfig {
        noise_levels: vec![0.0],
        policy_levels: vec![1.0],
        ..TrajectoryConfig::default()
    };
    let learner = fixed(vec![Action::Stop]);
    let t = run_with(1, &cfg, &learner);
    let expert = run(1, &cfg_without_learner(), 3);
    assert!(t.success);
    assert_eq!(t.poses, expert.poses);
    assert_eq!(t.pose_labels, expert.pose_labels);
    assert!(t.decisions.iter().all(|d| d.executor == Executor::Expert));
    let texts = |t: &Trajectory| -> Vec<String> {
        t.decisions.iter().map(|d| d.action_text.clone()).collect()
    };
    assert_eq!(texts(&t), texts(&expert));
}

fn cfg_without_learner() -> TrajectoryConfig {
    TrajectoryConfig {
        noise_levels: vec![0.0],
        ..TrajectoryConfig::default()
    }
}

#[test]
fn a_share_without_a_learner_is_an_error_and_shares_are_deterministic() {
    let (mut task, renderer) = source().task(0).unwrap();
    let cfg = TrajectoryConfig {
        policy_levels: vec![0.5],
        ..TrajectoryConfig::default()
    };
    let e = rollout(&mut task, &renderer, &cfg, 0, 0, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&task.episode.episode_id.0) && e.contains("policy_from"),
        "{e}"
    );
    let bad = TrajectoryConfig {
        policy_levels: vec![-0.1],
        ..TrajectoryConfig::default()
    };
    let learner = fixed(vec![Action::MoveForward]);
    let e = rollout(&mut task, &renderer, &bad, 0, 0, Some(&learner)).unwrap_err();
    assert!(e.to_string().contains("policy_levels"), "{e}");
    // Half the decisions by the learner: equal across runs, and some of each executor.
    let src = source();
    let indices = [0, 1, 2];
    let a = rollouts(src, &indices, &cfg, 5, Some(&learner), &|_| {}).unwrap();
    let b = rollouts(src, &indices, &cfg, 5, Some(&learner), &|_| {}).unwrap();
    assert_eq!(a, b);
    let by = |x: Executor| {
        a.iter()
            .flat_map(|t| &t.decisions)
            .filter(|d| d.executor == x)
            .count()
    };
    assert!(by(Executor::Policy) > 0 && by(Executor::Expert) > 0);
    // Without a learner the noise draws are the ones a learner-free config always gave.
    let plain = TrajectoryConfig::default();
    let c = rollouts(src, &indices, &plain, 5, None, &|_| {}).unwrap();
    for (x, y) in a.iter().zip(&c) {
        assert_eq!(x.noise, y.noise);
    }
}

#[test]
fn a_wider_stop_radius_stops_the_expert_earlier_inside_it() {
    let src = source();
    let wide = TrajectoryConfig {
        stop_radius: Some(1.5),
        ..cfg(0.0)
    };
    let mut shorter = 0;
    for i in 0..EPISODES {
        let narrow = run(i, &cfg(0.0), 1);
        let t = run(i, &wide, 1);
        assert!(t.success, "episode {} did not succeed", t.episode_id);
        assert_eq!(t.decisions.last().unwrap().action_text, "stop");
        // Only the last decision is a stop, and it is taken inside the radius.
        assert!(t.decisions[..t.decisions.len() - 1]
            .iter()
            .all(|d| d.action_text != "stop"));
        let (task, _) = src.task(i).unwrap();
        let end = t.poses.last().unwrap().position;
        let d = task.distance_from(end);
        assert!(
            d < 1.5,
            "episode {}: stopped {d:.2} m from the goal",
            t.episode_id
        );
        // The same route, cut where the radius is first entered (the last pose is the
        // STOP's, a repeat of the one before).
        let k = t.poses.len() - 1;
        assert!(k < narrow.poses.len());
        assert_eq!(t.poses[..k], narrow.poses[..k]);
        shorter += usize::from(t.poses.len() < narrow.poses.len());
    }
    assert!(shorter > 0, "no episode ended earlier with a 1.5 m radius");
    let (mut task, renderer) = src.task(0).unwrap();
    for bad in [0.0, 3.0, f64::NAN] {
        let c = TrajectoryConfig {
            stop_radius: Some(bad),
            ..cfg(0.0)
        };
        let e = rollout(&mut task, &renderer, &c, 0, 0, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("stop_radius"), "{e}");
    }
}
