//! `adanav eval --model openai` end to end (the library run behind the command): a tiny
//! generated dataset, a mock server playing a scripted navigator, records.jsonl, scoring,
//! throughput and --resume.

#[path = "../../model/tests/common/mod.rs"]
mod common;

use std::collections::HashMap;
use std::sync::Mutex;

use adanav::ModeSetKind;
use adanav_model::parse::Fallback;
use adanav_model::{OpenAiConfig, OpenAiModel, SimEnvConfig};
use adanav_run::{read_records, run_eval, AgentSpec, EvalOptions, Reasoning, Throughput};
use adanav_sim::dataset::{generate_dataset, DatasetConfig};
use adanav_sim::Action;
use common::*;

#[test]
fn eval_runs_scores_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let dcfg = DatasetConfig {
        train_episodes: 0,
        val_seen_episodes: 0,
        val_unseen_episodes: 4,
        train_houses: 0,
        val_unseen_houses: 1,
        ..DatasetConfig::default()
    };
    generate_dataset(&dcfg, &data, &|_| {}).unwrap();
    let episodes = data.join("r2r/val_unseen/val_unseen.json.gz");
    assert!(episodes.exists());

    // A scripted navigator: per episode (keyed by instruction) a fixed answer sequence with
    // one unparseable answer; reasoning calls (no logprobs) get a description.
    let script = [
        "The next action is move forward 75 cm",
        "The next action is turn left 30 degrees",
        "Hmm, hard to say.",
        "The next action is move forward 50 cm",
        "The next action is turn right 15 degrees",
        "The next action is stop",
    ];
    let counts: Mutex<HashMap<String, usize>> = Mutex::new(HashMap::new());
    let server = MockServer::start(move |_, body| {
        let text = prompt_text(body);
        if body.get("logprobs").is_none() {
            let t = "I see a hallway with a door on the left.";
            return Reply::ok(llamacpp(t, &words(t)));
        }
        let mut c = counts.lock().unwrap();
        let n = c
            .entry(
                text.split("Your assigned task")
                    .nth(1)
                    .unwrap_or("")
                    .split('\n')
                    .next()
                    .unwrap_or("")
                    .to_string(),
            )
            .or_insert(0);
        let answer = script[(*n).min(script.len() - 1)];
        *n += 1;
        Reply::ok(vllm(answer, &words(answer)))
    });
    let cfg = OpenAiConfig {
        base_urls: vec![server.url()],
        model_name: "navila".into(),
        vocab_size: 1000,
        retries: 2,
        backoff_initial_ms: 10,
        parser: adanav_model::ParserConfig {
            fallback: Fallback::TurnLeft,
            ..Default::default()
        },
        ..OpenAiConfig::default()
    };
    let out = dir.path().join("run");
    let opts = EvalOptions {
        episodes: episodes.clone(),
        gt: None,
        out: out.clone(),
        agent: AgentSpec {
            reasoning: Reasoning::Every(2),
            modes: ModeSetKind::All,
            seed: 0,
            parse_fallback: Action::TurnLeft,
            sim: SimEnvConfig::default(),
            policy: None,
        },
        limit: Some(3),
        batch: 2,
        resume: false,
        model_id: cfg.identity(),
    };
    let mut model = OpenAiModel::new(cfg.clone()).unwrap();
    let s = run_eval(&mut model, &opts, |_| {}).unwrap();
    assert_eq!((s.ran, s.skipped), (3, 0));
    let records = read_records(&out.join("records.jsonl")).unwrap();
    assert_eq!(records.len(), 3);
    for r in &records {
        assert_eq!(r.parse_failures, 1, "{}", r.episode_id);
        assert!(r.steps.last().unwrap().stop);
        assert!(r.total_reasoning_calls() >= 1);
        let with_entropy: Vec<_> = r.steps.iter().filter(|s| s.entropy.is_some()).collect();
        assert!(!with_entropy.is_empty());
        assert!(with_entropy
            .iter()
            .all(|s| s.entropy_upper.unwrap() >= s.entropy.unwrap()));
        assert!(with_entropy.iter().all(|s| s.missing_mass.is_some()));
    }
    let report = s.report.expect("gt file found beside the episodes");
    assert_eq!(report.episodes, 3);
    assert_eq!(report.with_trajectory, 3);
    assert!(out.join("metrics.json").exists());
    let st = model.stats();
    assert!(st.requests > 0 && st.reasoning_calls > 0 && st.parse_failures == 3);
    let t = Throughput::new(s.ran, s.wall_s, st);
    assert!(t.requests_per_s > 0.0 && t.completion_tokens_per_s > 0.0);
    println!("mock eval: {}", t.table());

    // Without --resume the existing records are protected; with it nothing is rerun.
    let mut model = OpenAiModel::new(cfg.clone()).unwrap();
    let err = run_eval(&mut model, &opts, |_| {}).unwrap_err().to_string();
    assert!(err.contains("--resume"), "{err}");
    let resumed = EvalOptions {
        resume: true,
        ..opts
    };
    let s2 = run_eval(&mut model, &resumed, |_| {}).unwrap();
    assert_eq!((s2.ran, s2.skipped), (0, 3));
    assert_eq!(model.stats().requests, 0);
    assert_eq!(read_records(&out.join("records.jsonl")).unwrap().len(), 3);

    // Resuming with another trigger or another served model is refused, naming what
    // differs; the records stay as they were.
    let other_trigger = EvalOptions {
        agent: AgentSpec {
            reasoning: Reasoning::Always,
            ..resumed.agent.clone()
        },
        ..resumed.clone()
    };
    let err = run_eval(&mut model, &other_trigger, |_| {})
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("run.json") && err.contains("reasoning"),
        "{err}"
    );
    let other_model = EvalOptions {
        model_id: OpenAiConfig {
            model_name: "another-model".into(),
            ..cfg.clone()
        }
        .identity(),
        ..resumed.clone()
    };
    let err = run_eval(&mut model, &other_model, |_| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("model") && !err.contains("reasoning"), "{err}");
    assert_eq!(model.stats().requests, 0);
    assert_eq!(read_records(&out.join("records.jsonl")).unwrap().len(), 3);
    // A larger limit extends the same run.
    let extended = EvalOptions {
        limit: Some(4),
        ..resumed
    };
    let s3 = run_eval(&mut model, &extended, |_| {}).unwrap();
    assert_eq!((s3.ran, s3.skipped), (1, 3));
}
