//! The batched inference engine against candle's reference decoding, on the committed
//! checkpoints: the same decisions, the entropies to a stated tolerance, and records that do
//! not depend on how slots are batched.

use adanav::ModeSetKind;
use adanav_eval::EpisodeRecord;
use adanav_run::{read_records, run_eval, AgentSpec, EvalOptions, Reasoning};
use adanav_sim::Action;
use adanav_vla::{EmbeddedModel, GenerationConfig};

/// Entropies (nats) of the engine and of candle agree within this; decisions are equal.
const ENTROPY_TOLERANCE: f64 = 1e-4;

mod support;
use support::checkpoint;

/// A generated validation split of `n` episodes in two unseen houses.
fn val_set(n: usize) -> (tempfile::TempDir, std::path::PathBuf) {
    support::val_set(n, 2)
}

/// Evaluates `n` episodes of `episodes` with the model in `dir`, reasoning at every step in
/// the summary mode (with instruction spans where `spans`).
fn records(
    dir: &std::path::Path,
    episodes: &std::path::Path,
    n: usize,
    batch: usize,
    reference: bool,
    spans: bool,
) -> Vec<EpisodeRecord> {
    let mut model = EmbeddedModel::from_checkpoint(dir).unwrap();
    model.set_reference_decoding(reference);
    model.set_generation(GenerationConfig {
        instruction_spans: spans,
        ..GenerationConfig::default()
    });
    let out = tempfile::tempdir().unwrap();
    let mut sim = model.sim_config();
    sim.agent.max_steps = 60;
    let opts = EvalOptions {
        episodes: episodes.to_path_buf(),
        gt: None,
        out: out.path().to_path_buf(),
        agent: AgentSpec {
            reasoning: Reasoning::Always,
            modes: ModeSetKind::Single(adanav_eval::ReasoningMode::Summary),
            seed: 0,
            parse_fallback: Action::Stop,
            sim,
            policy: None,
        },
        limit: Some(n),
        batch,
        resume: false,
        model_id: serde_json::json!({}),
    };
    run_eval(&mut model, &opts, |_| {}).unwrap();
    let mut r = read_records(&out.path().join("records.jsonl")).unwrap();
    r.sort_by(|a, b| a.episode_id.cmp(&b.episode_id));
    r
}

/// Asserts equal decisions and texts, entropies within `tol` (0: bit for bit).
fn assert_same(a: &[EpisodeRecord], b: &[EpisodeRecord], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: episode counts");
    let mut steps = 0;
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.episode_id, y.episode_id);
        assert_eq!(
            x.steps.len(),
            y.steps.len(),
            "{what}: steps of {}",
            x.episode_id
        );
        for (i, (s, t)) in x.steps.iter().zip(&y.steps).enumerate() {
            let at = format!("{what}: episode {} step {i}", x.episode_id);
            assert_eq!(s.action, t.action, "{at}");
            assert_eq!(s.action_text, t.action_text, "{at}");
            assert_eq!(s.reasoning_text, t.reasoning_text, "{at}");
            assert_eq!(s.position, t.position, "{at}");
            match (s.entropy, t.entropy) {
                (Some(p), Some(q)) if tol == 0.0 => assert_eq!(p.to_bits(), q.to_bits(), "{at}"),
                (Some(p), Some(q)) => assert!((p - q).abs() <= tol, "{at}: {p} vs {q}"),
                (p, q) => assert_eq!(p, q, "{at}"),
            }
            steps += 1;
        }
    }
    assert!(steps > 40, "{what}: only {steps} steps compared");
}

#[test]
fn the_engine_decodes_as_candle_does_on_the_committed_checkpoints() {
    let (_data, episodes) = val_set(6);
    for (name, spans) in [("vla-phase10", true), ("vla-base", false)] {
        let dir = checkpoint(name);
        let reference = records(&dir, &episodes, 6, 3, true, spans);
        let engine = records(&dir, &episodes, 6, 3, false, spans);
        assert_same(&reference, &engine, ENTROPY_TOLERANCE, name);
    }
}

#[test]
fn engine_records_do_not_depend_on_the_batch() {
    let (_data, episodes) = val_set(6);
    let dir = checkpoint("vla-phase10");
    let one = records(&dir, &episodes, 6, 1, false, true);
    let six = records(&dir, &episodes, 6, 6, false, true);
    assert_same(&one, &six, 0.0, "batch 1 vs 6");
}
