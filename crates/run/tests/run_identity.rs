//! The run identity in `run.json` across versions: a run started before identities held
//! the simulator settings field by field (version 1) still resumes; a setting added since
//! (missing from the file) counts as its default; a changed setting is refused by name; a
//! file from a newer version is refused with what to do.

mod support;

use adanav::ModeSetKind;
use adanav_model::SimEnvConfig;
use adanav_run::{run_eval, AgentSpec, EvalOptions, Reasoning, RUN_FILE, RUN_IDENTITY_VERSION};
use adanav_sim::Action;
use adanav_vla::EmbeddedModel;

#[test]
fn old_identities_resume_new_defaults_are_accepted_and_changes_are_refused() {
    let (_data, episodes) = support::val_set(3, 1);
    let mut model = EmbeddedModel::from_checkpoint(&support::checkpoint("vla-phase10")).unwrap();
    let mut sim = model.sim_config();
    sim.agent.max_steps = 8;
    let out = tempfile::tempdir().unwrap();
    let opts = |limit: usize, sim: SimEnvConfig| EvalOptions {
        episodes: episodes.clone(),
        gt: None,
        out: out.path().to_path_buf(),
        agent: AgentSpec {
            reasoning: Reasoning::None,
            modes: ModeSetKind::Single(adanav_eval::ReasoningMode::Summary),
            seed: 0,
            parse_fallback: Action::Stop,
            sim,
            policy: None,
        },
        limit: Some(limit),
        batch: 1,
        resume: true,
        model_id: serde_json::json!({"test": "identity"}),
    };
    run_eval(&mut model, &opts(1, sim), |_| {}).unwrap();
    let path = out.path().join(RUN_FILE);
    let read = || -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
    };
    let write = |v: &serde_json::Value| std::fs::write(&path, v.to_string()).unwrap();
    let v2 = read();
    assert_eq!(v2["version"], RUN_IDENTITY_VERSION);
    assert_eq!(v2["sim"]["agent"]["max_steps"], 8, "{v2}");

    // Version 1: no version key and the settings as one debug string. It resumes, and the
    // file stays as it was.
    let mut v1 = v2.clone();
    v1.as_object_mut().unwrap().remove("version");
    v1["sim"] = serde_json::json!(format!("{sim:?}"));
    write(&v1);
    let s = run_eval(&mut model, &opts(2, sim), |_| {}).unwrap();
    assert_eq!((s.skipped, s.ran), (1, 1));
    assert_eq!(read(), v1);
    // ... and a version-1 file of other settings is refused, naming them.
    let mut other = sim;
    other.agent.max_steps = 9;
    let e = run_eval(&mut model, &opts(3, other), |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("sim") && e.contains("another run"), "{e}");

    // Version 2 without a setting the file's writer did not have: the default is assumed.
    let default = serde_json::to_value(SimEnvConfig::default()).unwrap();
    let mut older = v2.clone();
    let (key, _) = default["agent"]
        .as_object()
        .unwrap()
        .iter()
        .find(|(k, d)| v2["sim"]["agent"][k.as_str()] == **d)
        .expect("a setting at its default");
    older["sim"]["agent"].as_object_mut().unwrap().remove(key);
    write(&older);
    let s = run_eval(&mut model, &opts(3, sim), |_| {}).unwrap();
    assert_eq!((s.skipped, s.ran), (2, 1));
    // A changed setting is refused by name, and resuming again would not help.
    let err = run_eval(&mut model, &opts(3, other), |_| {}).unwrap_err();
    assert!(!err.resumable() && err.resume_hint().is_empty());
    let e = err.to_string();
    assert!(e.contains("(sim differs)"), "{e}");

    // A newer version's file: refused, saying so.
    let mut newer = v2.clone();
    newer["version"] = serde_json::json!(RUN_IDENTITY_VERSION + 1);
    write(&newer);
    let e = run_eval(&mut model, &opts(3, sim), |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("newer adanav"), "{e}");
}
