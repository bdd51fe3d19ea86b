//! The closed loop: simulator episodes driven over HTTP by simulated robots (a PNG frame
//! per primitive) give the same records as in-process `adanav eval` with the same
//! checkpoint, trigger and seed, timings aside.

mod common;

use adanav_eval::EpisodeRecord;
use adanav_run::{read_records, run_eval, AgentSpec, EvalOptions, Reasoning};
use adanav_serve::sim_robot::{run_sim_robots, FrameCodec};

fn untimed(mut r: EpisodeRecord) -> EpisodeRecord {
    r.wall_ms = 0.0;
    r.metrics = None;
    for s in &mut r.steps {
        s.model_ms = 0.0;
    }
    r
}

#[test]
fn http_episodes_match_in_process_eval() {
    let (_data, episodes) = common::dataset(4);
    let reasoning = Reasoning::Every(3);
    // In process: adanav eval's run.
    let mut model = common::model();
    let sim = model.sim_config();
    let out = tempfile::tempdir().unwrap();
    let parts = common::parts(&model, sim, reasoning);
    let opts = EvalOptions {
        episodes: episodes.clone(),
        gt: None,
        out: out.path().to_path_buf(),
        agent: AgentSpec {
            reasoning,
            modes: adanav::ModeSetKind::All,
            seed: parts.seed,
            parse_fallback: parts.cfg.parse_fallback,
            sim,
            policy: None,
        },
        limit: None,
        batch: 3,
        resume: false,
        model_id: serde_json::Value::Null,
    };
    run_eval(&mut model, &opts, |_| {}).unwrap();
    let mut want: Vec<EpisodeRecord> = read_records(&out.path().join("records.jsonl"))
        .unwrap()
        .into_iter()
        .map(untimed)
        .collect();
    want.sort_by(|a, b| a.episode_id.cmp(&b.episode_id));

    // Over HTTP: the same agent behind the server, two robots at once.
    let server_model = common::model();
    let server = common::Running::start(server_model, parts, common::config(sim));
    let eps = adanav_sim::read_episodes(&episodes).unwrap().episodes;
    let run = run_sim_robots(
        &server.client(),
        eps,
        sim,
        2,
        FrameCodec::Png,
        |_, _| Ok(()),
    )
    .unwrap();
    let mut got: Vec<EpisodeRecord> = run.records.into_iter().map(untimed).collect();
    got.sort_by(|a, b| a.episode_id.cmp(&b.episode_id));

    assert_eq!(got.len(), 4);
    let reasoned: usize = got.iter().map(|r| r.total_reasoning_calls() as usize).sum();
    assert!(reasoned > 0, "every-3 reasons at the first decision");
    for (g, w) in got.iter().zip(&want) {
        assert_eq!(g, w, "episode {}", w.episode_id);
    }
    assert_eq!(server.server.as_ref().unwrap().metrics.server_errors(), 0);
}
