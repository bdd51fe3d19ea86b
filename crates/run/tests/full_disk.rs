//! A run whose record writes fail ends with an error naming the records file, keeps only
//! whole records, and, once writes succeed again, resumes to the records of an
//! uninterrupted run. The process's file-size limit (`RLIMIT_FSIZE`) stands in for a full
//! disk: a write past it fails with `EFBIG` part way, as a write to a full disk fails with
//! `ENOSPC`. Alone in its test binary because the limit holds for the whole process.
#![cfg(target_os = "linux")]

mod support;

use adanav::ModeSetKind;
use adanav_run::{read_records, run_eval, AgentSpec, EvalOptions, EvalRunError, Reasoning};
use adanav_sim::Action;
use adanav_vla::EmbeddedModel;

fn set_file_size_limit(bytes: u64) {
    let lim = libc::rlimit {
        rlim_cur: bytes,
        rlim_max: libc::RLIM_INFINITY,
    };
    // SAFETY: plain syscalls on this process's limits and signal disposition.
    unsafe {
        // Without this the write past the limit kills the process (SIGXFSZ).
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
        assert_eq!(libc::setrlimit(libc::RLIMIT_FSIZE, &lim), 0);
    }
}

/// A records file's lines without their timings (wall and model milliseconds), sorted.
fn sorted_lines(path: &std::path::Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            let o = v.as_object_mut().unwrap();
            o.remove("wall_ms");
            for s in o["steps"].as_array_mut().unwrap() {
                s.as_object_mut().unwrap().remove("model_ms");
            }
            v.to_string()
        })
        .collect();
    v.sort();
    v
}

#[test]
fn a_run_whose_writes_fail_names_the_file_and_resumes_to_identical_records() {
    let (_data, episodes) = support::val_set(8, 2);
    let mut model = EmbeddedModel::from_checkpoint(&support::checkpoint("vla-phase10")).unwrap();
    let mut sim = model.sim_config();
    sim.agent.max_steps = 40;
    let opts = |out: &std::path::Path, resume: bool| EvalOptions {
        episodes: episodes.clone(),
        gt: None,
        out: out.to_path_buf(),
        agent: AgentSpec {
            reasoning: Reasoning::None,
            modes: ModeSetKind::Single(adanav_eval::ReasoningMode::Summary),
            seed: 0,
            parse_fallback: Action::Stop,
            sim,
            policy: None,
        },
        limit: None,
        batch: 2,
        resume,
        model_id: serde_json::json!({"test": "full disk"}),
    };
    let whole = tempfile::tempdir().unwrap();
    run_eval(&mut model, &opts(whole.path(), false), |_| {}).unwrap();
    let want = sorted_lines(&whole.path().join("records.jsonl"));
    assert_eq!(want.len(), 8);
    let sizes: Vec<u64> = std::fs::read_to_string(whole.path().join("records.jsonl"))
        .unwrap()
        .lines()
        .map(|l| l.len() as u64 + 1)
        .collect();
    let longest = *sizes.iter().max().unwrap();
    let total: u64 = sizes.iter().sum();

    // Room for a few records, not all: a later write fails part way through its line.
    let cut = tempfile::tempdir().unwrap();
    let limit = (total / 2).max(longest + 1);
    set_file_size_limit(limit);
    let err = run_eval(&mut model, &opts(cut.path(), false), |_| {}).unwrap_err();
    set_file_size_limit(libc::RLIM_INFINITY);
    let records = cut.path().join("records.jsonl");
    match &err {
        EvalRunError::Write { path, .. } => assert_eq!(path, &records),
        other => panic!("want a write error, got {other:?}"),
    }
    let msg = err.to_string();
    assert!(
        msg.contains("records.jsonl") && msg.contains("File too large"),
        "{msg}"
    );
    assert!(err.resumable(), "{msg}");
    assert!(!err.resume_hint().is_empty());
    // Only whole records were kept, each one the uninterrupted run's: the torn line of the
    // failed write was cut off at once (checked before reading, which would also drop it).
    assert!(
        std::fs::read(&records).unwrap().ends_with(b"\n"),
        "a torn line was left"
    );
    let kept = read_records(&records).unwrap();
    assert!(!kept.is_empty() && kept.len() < 8, "{} kept", kept.len());
    for line in sorted_lines(&records) {
        assert!(
            want.contains(&line),
            "a kept record differs from the uninterrupted run's"
        );
    }

    // Space freed: the resume finishes the run, and its records are the uninterrupted run's.
    let s = run_eval(&mut model, &opts(cut.path(), true), |_| {}).unwrap();
    assert_eq!(s.skipped, kept.len());
    assert_eq!(sorted_lines(&records), want);
}
