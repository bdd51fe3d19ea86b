//! Opt-in integration test against a real llama.cpp `llama-server` (docs/SERVING.md).
//! Runs only when `ADANAV_LLAMA_SERVER=/path/to/llama-server` is set (otherwise it prints
//! why it skipped); `ADANAV_PYTHON` names a Python with PyPI `gguf` (default `python3`).
//!
//! It writes a tiny random-weight llama GGUF and a LLaVA-style mmproj
//! (scripts/llama_server_it/make_tiny_gguf.py), starts `llama-server --offline` on
//! 127.0.0.1 with `--mmproj`, runs a few episodes with images through the eval run, and
//! checks that the entropy bracket from top-20 log-probs holds the exact entropy from a
//! full-vocabulary reply (top_logprobs = V) for the same greedy generation.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use adanav::{action_entropy, ActRequest, EntropyBound, EpisodeStart, NavModel};
use adanav_model::{OpenAiConfig, OpenAiModel, RgbFrame, SimEnvConfig};
use adanav_run::{run_eval, AgentSpec, EvalOptions, Reasoning, Throughput};
use adanav_sim::dataset::{generate_dataset, DatasetConfig};
use adanav_sim::Action;

struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn wait_healthy(port: u16, server: &mut Server) {
    let t0 = Instant::now();
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .timeout_global(Some(Duration::from_secs(2)))
        .http_status_as_error(false)
        .build()
        .into();
    while t0.elapsed() < Duration::from_secs(60) {
        if let Ok(Some(status)) = server.0.try_wait() {
            panic!("llama-server exited early with {status}");
        }
        if let Ok(r) = agent.get(&format!("http://127.0.0.1:{port}/health")).call() {
            if r.status().as_u16() == 200 {
                return;
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    panic!("llama-server not healthy after 60 s");
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

#[test]
#[ignore = "opt-in: needs a llama-server binary in ADANAV_LLAMA_SERVER (docs/SERVING.md)"]
fn llama_server_episodes_and_entropy_bracket() {
    let Ok(bin) = std::env::var("ADANAV_LLAMA_SERVER") else {
        panic!("set ADANAV_LLAMA_SERVER=/path/to/llama-server to run this test (docs/SERVING.md)");
    };
    let python = std::env::var("ADANAV_PYTHON").unwrap_or_else(|_| "python3".into());
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(&python)
        .arg(repo_root().join("scripts/llama_server_it/make_tiny_gguf.py"))
        .arg(dir.path())
        .output()
        .expect("run make_tiny_gguf.py");
    assert!(
        out.status.success(),
        "make_tiny_gguf.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let vocab: usize = String::from_utf8_lossy(&out.stdout).trim().parse().unwrap();
    let port = free_port();
    let log = std::fs::File::create(dir.path().join("server.log")).unwrap();
    let mut server = Server(
        Command::new(&bin)
            .args(["-m"])
            .arg(dir.path().join("tiny-llama.gguf"))
            .arg("--mmproj")
            .arg(dir.path().join("tiny-mmproj.gguf"))
            .args([
                "--host",
                "127.0.0.1",
                "--port",
                &port.to_string(),
                "--offline",
                "--jinja",
            ])
            .args(["-c", "8192", "-np", "2", "-t", "2", "--no-warmup"])
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("start llama-server"),
    );
    wait_healthy(port, &mut server);
    let url = format!("http://127.0.0.1:{port}/v1");
    eprintln!("llama-server up at {url}, vocabulary {vocab}");

    // 1. Entropy: the same greedy generation with top-20 and with the whole vocabulary.
    let base = OpenAiConfig {
        base_urls: vec![url.clone()],
        model_name: "tiny".into(),
        vocab_size: vocab,
        action_max_tokens: 8,
        reasoning_max_tokens: 16,
        history_frames: 2,
        concurrency: 2,
        ..OpenAiConfig::default()
    };
    let frame = RgbFrame {
        width: 64,
        height: 64,
        rgb: (0..64 * 64 * 3).map(|i| (i * 7 % 251) as u8).collect(),
    };
    let run = |k: i32| {
        let mut m = OpenAiModel::new(OpenAiConfig {
            top_logprobs: k,
            ..base.clone()
        })
        .unwrap();
        m.begin_all(&[EpisodeStart {
            episode_id: "e".into(),
            instruction: "Walk forward and stop at the door.".into(),
            seed: 1,
        }])
        .unwrap();
        let o = m
            .act(&[ActRequest {
                slot: 0,
                obs: &frame,
            }])
            .unwrap()
            .remove(0);
        let d = m.last_act(0).unwrap().clone();
        (o, d)
    };
    let (top20, d20) = run(20);
    let (full, dfull) = run(vocab as i32);
    eprintln!("generated text (bytes rebuilt): {:?}", d20.token_text);
    assert_eq!(
        d20.token_text, dfull.token_text,
        "greedy decoding must repeat"
    );
    let h20 = action_entropy(&top20.distributions, EntropyBound::Lower);
    let exact = action_entropy(&full.distributions, EntropyBound::Lower);
    eprintln!(
        "entropy over {} tokens: top-20 bracket [{:.6}, {:.6}] (max missing mass {:.4}); full-vocabulary exact {:.6} (missing {:.2e}); ln V = {:.6}",
        top20.distributions.num_tokens(),
        h20.lower,
        h20.upper,
        h20.max_missing_mass,
        exact.lower,
        exact.max_missing_mass,
        (vocab as f64).ln()
    );
    assert!(
        exact.max_missing_mass < 1e-3,
        "full list must cover the vocabulary"
    );
    assert!((exact.upper - exact.lower).abs() < 1e-3);
    assert!(h20.lower <= exact.lower + 1e-4 && exact.lower <= h20.upper + 1e-4);

    // 2. A few episodes with images through the eval run.
    let data = dir.path().join("data");
    let dcfg = DatasetConfig {
        train_episodes: 0,
        val_seen_episodes: 0,
        val_unseen_episodes: 2,
        train_houses: 0,
        val_unseen_houses: 1,
        ..DatasetConfig::default()
    };
    generate_dataset(&dcfg, &data, &|_| {}).unwrap();
    let mut sim = SimEnvConfig::default();
    sim.agent.max_steps = 10; // a random model rarely says stop
    sim.camera = adanav_sim::render::Camera::with_size(64, 64);
    let opts = EvalOptions {
        episodes: data.join("r2r/val_unseen/val_unseen.json.gz"),
        gt: None,
        out: dir.path().join("run"),
        agent: AgentSpec {
            reasoning: Reasoning::Every(3),
            modes: adanav::ModeSetKind::All,
            seed: 0,
            parse_fallback: Action::TurnLeft,
            sim,
            policy: None,
        },
        limit: Some(2),
        batch: 2,
        resume: false,
        model_id: serde_json::Value::Null,
    };
    let mut model = OpenAiModel::new(OpenAiConfig {
        parser: adanav_model::ParserConfig {
            fallback: adanav_model::Fallback::TurnLeft,
            ..Default::default()
        },
        ..base
    })
    .unwrap();
    let s = run_eval(&mut model, &opts, |l| eprintln!("{l}")).unwrap();
    assert_eq!(s.ran, 2);
    let report = s.report.unwrap();
    eprint!("{}", report.table());
    let t = Throughput::new(s.ran, s.wall_s, model.stats());
    eprint!("{}", t.table());
    assert!(model.stats().requests > 0 && model.stats().failures == 0);
}
