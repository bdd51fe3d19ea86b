//! `adanav eval --reasoning none` -> `adanav calibrate` -> `adanav train` end to end against
//! an in-process mock OpenAI-compatible server (the model crate's replay server) playing a
//! scripted navigator with non-trivial token distributions, on a tiny generated dataset.

#[path = "../../model/tests/common/mod.rs"]
mod common;

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;
use std::sync::Mutex;

use adanav_sim::dataset::{generate_dataset, DatasetConfig};
use common::*;

fn adanav(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_adanav"))
        .args(args)
        .output()
        .unwrap()
}

/// `adanav eval --model openai` against the mock on `episodes`, plus `extra` flags.
fn eval(
    url: &str,
    episodes: &Path,
    reasoning: &str,
    out: &Path,
    extra: &[&str],
) -> std::process::Output {
    let mut a = vec![
        "eval",
        "--model",
        "openai",
        "--base-url",
        url,
        "--model-name",
        "mock",
        "--episodes",
        episodes.to_str().unwrap(),
        "--reasoning",
        reasoning,
        "--out",
        out.to_str().unwrap(),
    ];
    a.extend_from_slice(extra);
    adanav(&a)
}

fn ok(out: &std::process::Output) -> String {
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{text}");
    text
}

/// A navigator that walks a few steps then stops; the action tokens' probability varies with
/// the request number so step entropies differ.
fn navigator() -> MockServer {
    let script = [
        "The next action is move forward 75 cm",
        "The next action is turn left 30 degrees",
        "The next action is move forward 50 cm",
        "The next action is stop",
    ];
    let counts: Mutex<HashMap<String, usize>> = Mutex::new(HashMap::new());
    MockServer::start(move |n, body| {
        if body.get("logprobs").is_none() {
            let t = "I am in a hallway; the doorway to the kitchen is ahead.";
            return Reply::ok(vllm(t, &words(t)));
        }
        let key = prompt_text(body)
            .split("Your assigned task")
            .nth(1)
            .unwrap_or("")
            .split('\n')
            .next()
            .unwrap_or("")
            .to_string();
        let mut c = counts.lock().unwrap();
        let k = c.entry(key).or_insert(0);
        let answer = script[(*k).min(script.len() - 1)];
        *k += 1;
        let p = 0.45 + 0.05 * ((n * 7) % 10) as f64;
        let toks: Vec<Tok> = words(answer)
            .into_iter()
            .map(|mut t| {
                t.logprob = p.ln();
                t.top = vec![
                    (t.bytes.clone(), p.ln()),
                    (b" other".to_vec(), (1.0 - p).ln()),
                ];
                t
            })
            .collect();
        Reply::ok(vllm(answer, &toks))
    })
}

fn read_lines(p: &Path) -> usize {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .count()
}

#[test]
fn eval_calibrate_train_and_resume() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let dcfg = DatasetConfig {
        train_episodes: 2,
        val_seen_episodes: 0,
        val_unseen_episodes: 3,
        train_houses: 1,
        val_unseen_houses: 1,
        ..DatasetConfig::default()
    };
    generate_dataset(&dcfg, &data, &|_| {}).unwrap();
    let server = navigator();
    let url = server.url();
    let val = data.join("r2r/val_unseen/val_unseen.json.gz");
    let train = data.join("r2r/train/train.json.gz");
    let base = dir.path().join("base");
    let base_s = base.to_str().unwrap();

    // 1. A run without reasoning gives the per-step entropies.
    ok(&eval(&url, &val, "none", &base, &[]));
    // The oracle-reasoning diagnostic inserts texts into the embedded model only.
    let refused = eval(
        &url,
        &val,
        "always",
        &dir.path().join("oracle"),
        &["--reasoning-text", "oracle"],
    );
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        err.contains("--reasoning-text oracle needs --model embedded"),
        "{err}"
    );

    // 2. tau0 from the per-episode maxima.
    let records = base.join("records.jsonl");
    let text = ok(&adanav(&[
        "calibrate",
        "--records",
        records.to_str().unwrap(),
        "--percentile",
        "85",
        "--out",
        base_s,
    ]));
    assert!(text.contains("tau0 ="), "{text}");
    let cal: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(base.join("calibration.json")).unwrap())
            .unwrap();
    let tau0 = cal["tau0"].as_f64().unwrap();
    // Two-entry top lists with p in [0.45, 0.9]: every step entropy lies in (0, ln 2].
    assert!(
        tau0 > 0.0 && tau0 <= std::f64::consts::LN_2 + 1e-9,
        "{tau0}"
    );
    assert_eq!(cal["episodes"].as_u64(), Some(3));

    // 3. Heuristic-to-RL on the train split, then --resume refuses nothing and adds nothing.
    let run = dir.path().join("train");
    let run_s = run.to_str().unwrap();
    let cal_path = base.join("calibration.json");
    let train_args = [
        "train",
        "--model",
        "openai",
        "--base-url",
        &url,
        "--model-name",
        "mock",
        "--episodes",
        train.to_str().unwrap(),
        "--calibration",
        cal_path.to_str().unwrap(),
        "--iterations",
        "2",
        "--group-size",
        "2",
        "--out",
        run_s,
    ];
    ok(&adanav(&train_args));
    assert_eq!(read_lines(&run.join("train_log.jsonl")), 2);
    assert!(run.join("checkpoint.json").exists());
    assert!(run.join("calibration.json").exists());
    let again = adanav(&train_args);
    assert!(
        !again.status.success(),
        "a second run into the same --out must be refused"
    );
    let mut resume_args = train_args.to_vec();
    resume_args.push("--resume");
    ok(&adanav(&resume_args));
    assert_eq!(read_lines(&run.join("train_log.jsonl")), 2);

    // 4. Evaluate the trained policy (AdaNav, lambda at the end of training) and the prior
    //    alone ("w/o RL"); every decision is recorded, reasoning or not.
    for (name, extra) in [
        ("adanav", vec!["--uar", run_s]),
        ("prior", vec!["--calibration", cal_path.to_str().unwrap()]),
    ] {
        let out = dir.path().join(format!("eval-{name}"));
        ok(&eval(&url, &val, name, &out, &extra));
        assert_eq!(read_lines(&out.join("records.jsonl")), 3, "{name}");
        assert!(out.join("metrics.json").exists(), "{name}");
    }
    let bad = eval(&url, &val, "learned", &dir.path().join("eval-bad"), &[]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--uar"));

    // Calibrating on a run that reasoned is refused.
    let reasoned = dir.path().join("reasoned");
    ok(&eval(&url, &val, "always", &reasoned, &["--limit", "1"]));
    let bad = adanav(&[
        "calibrate",
        "--records",
        reasoned.join("records.jsonl").to_str().unwrap(),
        "--out",
        reasoned.to_str().unwrap(),
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("without reasoning"));
}
