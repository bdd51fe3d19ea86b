//! The runner with the embedded VLA: the oracle-reasoning diagnostic puts the oracle's text
//! of the pose in context, and a budget's threshold gives the asked rate on its calibration
//! episodes.

#[path = "../../vla/tests/common/mod.rs"]
mod common;
use common::*;

use adanav::{ActRequest, NavModel, TokenDistributions};
use adanav_eval::ReasoningMode;
use adanav_vla::vision::test_frame;

#[test]
fn oracle_reasoning_puts_the_oracle_text_of_the_pose_in_context() {
    use adanav::ModeSetKind;
    use adanav_run::oracle_reasoning::{OracleEnvSource, OracleReasoner};
    use adanav_run::{read_records, run_eval_in, AgentSpec, EvalOptions, Reasoning};
    use adanav_sim::config::AgentConfig;
    use adanav_sim::housegen::HouseConfig;
    use adanav_sim::{Action, Pose};
    use adanav_vla::oracle::{oracle_texts, progress_index, OracleInput};
    use adanav_vla::trajectory::{desired_heading, RolloutSource, TrajectoryConfig};

    // Inserting a text puts exactly it in the memory, and the next act reads it.
    let frame = test_frame(32, 32, 5);
    let mut model = model_of(tiny(5));
    model.begin_all(&[start("a")]).unwrap();
    let req = [ActRequest {
        slot: 0,
        obs: &frame,
    }];
    assert!(model
        .insert_reasoning(0, ReasoningMode::Summary, "done 1 of 2 .")
        .is_err());
    let before = model.act(&req).unwrap();
    // Longer than the tiny model's 12 reasoning tokens: truncated like a generated text.
    let long = "done 1 of 2 . now : stop near the blue table .";
    let n = model
        .insert_reasoning(0, ReasoningMode::Summary, long)
        .unwrap();
    assert_eq!(n, 12 + 1, "max_reason_tokens + EOS");
    let text = "done 1 of 2 . now : stop .";
    let n = model
        .insert_reasoning(0, ReasoningMode::Summary, text)
        .unwrap();
    assert_eq!(n as usize, text.split(' ').count() + 1, "words + EOS");
    assert_eq!(
        model.memory_texts(0).unwrap(),
        vec![(ReasoningMode::Summary, text.to_string())]
    );
    let after = model.act(&req).unwrap();
    let (TokenDistributions::FullLogits(a), TokenDistributions::FullLogits(b)) =
        (&before[0].distributions, &after[0].distributions)
    else {
        panic!()
    };
    assert!(a[0].iter().zip(&b[0]).any(|(x, y)| (x - y).abs() > 1e-4));

    // An evaluation with oracle texts: every reasoning text in the records is the oracle's
    // text of that mode, rebuilt independently at the decision's pose.
    let data = train_set(3);
    let episodes = data.path().join("r2r/train/train.json.gz");
    let out = tempfile::tempdir().unwrap();
    let mut sim = model.sim_config();
    sim.agent.max_steps = 12;
    let opts = EvalOptions {
        episodes: episodes.clone(),
        gt: None,
        out: out.path().to_path_buf(),
        agent: AgentSpec {
            reasoning: Reasoning::Always,
            modes: ModeSetKind::All,
            seed: 0,
            // The random model's texts seldom parse: walk on instead of stopping at once.
            parse_fallback: Action::MoveForward,
            sim,
            policy: None,
        },
        limit: Some(2),
        batch: 2,
        resume: false,
        model_id: serde_json::json!({"reasoning_text": "oracle"}),
    };
    let mut oracle = OracleReasoner::new(model);
    let s = run_eval_in(&mut oracle, &opts, |_| {}, OracleEnvSource::new).unwrap();
    assert_eq!(s.ran, 2);
    let records = read_records(&out.path().join("records.jsonl")).unwrap();
    let file = adanav_sim::read_episodes(&episodes).unwrap();
    let source = RolloutSource::new(
        file.episodes[..2].to_vec(),
        AgentConfig::default(),
        &HouseConfig::default(),
    )
    .unwrap();
    let tcfg = TrajectoryConfig::default();
    let mut checked = 0;
    for rec in &records {
        let i = source
            .episodes()
            .iter()
            .position(|e| e.episode_id.0 == rec.episode_id)
            .unwrap();
        let (task, renderer) = source.task(i).unwrap();
        let field = task.follower().field().clone();
        let mut pose = task.start();
        let mut progress = 0;
        for step in &rec.steps {
            progress = progress_index(&task.episode, pose.position, progress);
            if let (Some(mode), Some(got)) = (step.mode, step.reasoning_text.as_deref()) {
                let frame = renderer.render_full(&pose, &tcfg.oracle_camera).unwrap();
                let input = OracleInput {
                    house: &task.house,
                    episode: &task.episode,
                    pose,
                    frame: &frame,
                    desired_heading: desired_heading(&field, &pose),
                    distance_to_goal: task.distance_from(pose.position),
                    progress_index: progress,
                };
                assert_eq!(got, oracle_texts(&input, &tcfg.oracle).get(mode));
                checked += 1;
            }
            pose = Pose {
                position: step.position,
                heading: step.heading,
            };
        }
    }
    assert!(checked >= 4, "only {checked} reasoning steps checked");
}

/// A calls budget (`adanav eval --budget`): the chosen threshold is the probe nearest the
/// asked rate, a run at it reasons at exactly the rate the search reported on the
/// calibration episodes, and the search repeats itself.
#[test]
fn a_budget_threshold_gives_the_asked_rate_on_its_calibration_episodes() {
    use adanav_model::SimEnvSource;
    use adanav_run::budget::{calibrate_threshold, calls_per_episode, PROBES};
    use adanav_run::{AgentSpec, LearnedPolicy, Reasoning};
    let data = train_set(6);
    let episodes = adanav_sim::read_episodes(&data.path().join("r2r/train/train.json.gz"))
        .unwrap()
        .episodes;
    let mut model = model_of(tiny(3));
    let mut sim = model.sim_config();
    sim.agent.max_steps = 60;
    // An untrained network's texts seldom parse: turning on a parse failure (instead of
    // stopping) keeps its episodes going for many decisions.
    let source = SimEnvSource::new(episodes, sim).unwrap();
    // The prior calibrated on these episodes (as `adanav calibrate` does): tau0 at the
    // median of the per-episode maxima of H_score, so that the decisions' reasoning mass
    // spreads over (0, 1).
    let out = tempfile::tempdir().unwrap();
    let opts = adanav_run::EvalOptions {
        episodes: data.path().join("r2r/train/train.json.gz"),
        gt: None,
        out: out.path().to_path_buf(),
        agent: AgentSpec {
            reasoning: Reasoning::None,
            modes: adanav::ModeSetKind::All,
            seed: 0,
            parse_fallback: adanav_sim::Action::TurnLeft,
            sim,
            policy: None,
        },
        limit: None,
        batch: 3,
        resume: false,
        model_id: serde_json::Value::Null,
    };
    adanav_run::run_eval(&mut model, &opts, |_| {}).unwrap();
    let records = adanav_run::read_records(&out.path().join("records.jsonl")).unwrap();
    let cal = adanav::calibrate_tau0(&records, 50.0, adanav::CalibrationStatistic::HScore).unwrap();
    let prior = cal.apply(adanav::PriorConfig::in_spreads());
    let spec = AgentSpec {
        reasoning: Reasoning::None,
        modes: adanav::ModeSetKind::All,
        policy: Some(LearnedPolicy::prior_only(prior)),
        sim,
        parse_fallback: adanav_sim::Action::TurnLeft,
        seed: 0,
    };
    let always = calls_per_episode(&mut model, &spec, &source, 3).unwrap();
    let budget = 2.0;
    let point = calibrate_threshold(&mut model, &spec, &source, budget, 3, |_| {}).unwrap();
    assert_eq!(point.probes.len(), PROBES);
    assert_eq!(point.episodes, 6);
    let gap = |calls: f64| (calls - budget).abs();
    assert!(
        point
            .probes
            .iter()
            .all(|p| gap(p.1) >= gap(point.calls_per_episode)),
        "{point:?}"
    );
    assert!(
        gap(point.calls_per_episode) <= 0.5,
        "{point:?} (argmax {always:.2} calls/episode)"
    );
    let mut at = spec.clone();
    at.policy.as_mut().unwrap().threshold = Some(point.threshold);
    assert_eq!(
        calls_per_episode(&mut model, &at, &source, 3).unwrap(),
        point.calls_per_episode
    );
    let again = calibrate_threshold(&mut model, &spec, &source, budget, 2, |_| {}).unwrap();
    assert_eq!(again, point, "another batch size, the same search");
    // A budget that is not a number of calls is refused by name.
    let e = calibrate_threshold(&mut model, &spec, &source, 0.0, 3, |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("budget"), "{e}");
}
