//! Kill tests: `adanav eval`, `pretrain`, `train` and `demo` killed with SIGKILL part way (and a
//! record torn mid-write), then continued with `--resume`, end with exactly what an
//! uninterrupted run writes (timings aside): every episode once, no torn line kept, the
//! same weights bit for bit. A second process on a directory in use is refused.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod data;

use data::dataset;

const BIN: &str = env!("CARGO_BIN_EXE_adanav");

fn eval_cmd(episodes: &Path, out: &Path, resume: bool) -> Command {
    let mut c = Command::new(BIN);
    c.args([
        "eval",
        "--model",
        "embedded",
        "--reasoning",
        "every-3",
        "--batch",
        "1",
    ])
    .arg("--checkpoint")
    .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/vla-base"))
    .arg("--episodes")
    .arg(episodes)
    .arg("--out")
    .arg(out)
    .stdout(Stdio::null())
    .stderr(Stdio::piped());
    if resume {
        c.arg("--resume");
    }
    c
}

fn ok(mut c: Command) {
    let o = c.output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// The records of a run without their timings, in episode-id order.
fn records(dir: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(dir.join("records.jsonl")).unwrap();
    assert!(text.ends_with('\n'), "a torn last line was kept");
    let mut v: Vec<serde_json::Value> = text
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            let o = v.as_object_mut().unwrap();
            o.remove("wall_ms");
            for s in o["steps"].as_array_mut().unwrap() {
                let s = s.as_object_mut().unwrap();
                s.remove("model_ms");
            }
            v
        })
        .collect();
    v.sort_by(|a, b| a["episode_id"].as_str().cmp(&b["episode_id"].as_str()));
    v
}

fn lines(path: &Path) -> usize {
    std::fs::read_to_string(path)
        .map(|t| t.lines().count())
        .unwrap_or(0)
}

/// Starts `c`, waits until `ready()` holds, then SIGKILLs it (no cleanup runs).
fn kill_when(mut c: Command, ready: impl Fn() -> bool) {
    let mut child = c.spawn().unwrap();
    let t0 = Instant::now();
    while !ready() {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the run ended ({status}) before it could be killed");
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "never ready");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    let _ = child.wait();
}

#[test]
fn a_killed_eval_resumes_to_the_uninterrupted_records() {
    let (_data, episodes) = dataset(8, 8);
    let full = tempfile::tempdir().unwrap();
    ok(eval_cmd(&episodes, full.path(), false));
    let want = records(full.path());
    assert_eq!(want.len(), 8);

    // Killed after its first records, then resumed.
    let part = tempfile::tempdir().unwrap();
    let rec = part.path().join("records.jsonl");
    kill_when(eval_cmd(&episodes, part.path(), false), || lines(&rec) >= 2);
    let n = lines(&rec);
    assert!((2..8).contains(&n), "{n} records at the kill");
    // A second process on the same directory while one runs is refused (the lock).
    let mut holder = eval_cmd(&episodes, part.path(), true).spawn().unwrap();
    let lock = part.path().join(".adanav.lock");
    let pid = holder.id().to_string();
    let t0 = Instant::now();
    while std::fs::read_to_string(&lock)
        .map(|t| t.trim() != pid)
        .unwrap_or(true)
    {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the holder never locked"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    let second = eval_cmd(&episodes, part.path(), true).output().unwrap();
    let _ = holder.kill();
    let _ = holder.wait();
    let e = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success() && e.contains("in use"), "{e}");
    // As if killed during a write: a torn last line.
    let mut text = std::fs::read_to_string(&rec).unwrap();
    let first = text.lines().next().unwrap().to_string();
    text.push_str(&first[..first.len() / 2]);
    std::fs::write(&rec, text).unwrap();
    ok(eval_cmd(&episodes, part.path(), true));
    assert_eq!(records(part.path()), want);
}

/// A `--resume` started the moment its predecessor was SIGKILLed, before the kernel has
/// closed the dying process's files (as a scheduler requeues a preempted job), is not
/// refused as "in use": the lock of an exiting holder is waited for, a bounded time. Each
/// round's next run is limited to the first episode, so it ends quickly once it holds the
/// lock.
#[test]
fn a_resume_right_after_a_kill_waits_for_the_dying_holder() {
    let (_data, episodes) = dataset(0, 8);
    let out = tempfile::tempdir().unwrap();
    let lock = out.path().join(".adanav.lock");
    let run_json = out.path().join("run.json");
    for round in 0..4 {
        let mut holder = eval_cmd(&episodes, out.path(), round > 0).spawn().unwrap();
        let pid = holder.id().to_string();
        let t0 = Instant::now();
        while std::fs::read_to_string(&lock)
            .map(|t| t.trim() != pid)
            .unwrap_or(true)
            || !run_json.is_file()
        {
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "the holder never started"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        // SIGKILL, and the next run at once: the holder is not reaped (not even waited for).
        holder.kill().unwrap();
        let mut next = eval_cmd(&episodes, out.path(), true);
        next.args(["--limit", "1"]);
        let o = next.output().unwrap();
        let _ = holder.wait();
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(
            !e.contains("in use"),
            "round {round}: refused as in use: {e}"
        );
        assert!(o.status.success(), "round {round}: {e}");
    }
}

/// A pretraining config of the tiny architecture on `episodes` (train split).
fn pretrain_config(dir: &Path, episodes: &Path) -> PathBuf {
    let p = dir.join("pretrain.toml");
    let text = format!(
        r#"seed = 3
episodes = "{}"
epochs = 6
trajectories_per_batch = 1
action_samples = 4
reason_samples = 2
warmup_batches = 1
checkpoint_every = 1
log_every = 1

[model]
image_width = 32
image_height = 32
patch_dims = [8, 8]
d_model = 16
n_layers = 2
n_heads = 2
mlp_ratio = 2
max_seq = 512
action_history = 2
reason_history = 4
max_reason_tokens = 12
"#,
        episodes.display()
    );
    std::fs::write(&p, text).unwrap();
    p
}

fn pretrain_cmd(config: &Path, out: &Path, resume: bool) -> Command {
    let mut c = Command::new(BIN);
    c.arg("pretrain")
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    if resume {
        c.arg("--resume");
    }
    c
}

fn batches_done(out: &Path) -> u64 {
    std::fs::read_to_string(out.join("pretrain_state.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["batches_done"].as_u64())
        .unwrap_or(0)
}

#[test]
fn a_killed_pretraining_resumes_to_the_same_weights() {
    let (data, _) = dataset(4, 1);
    let train = data.path().join("r2r/train/train.json.gz");
    let cfgdir = tempfile::tempdir().unwrap();
    let cfg = pretrain_config(cfgdir.path(), &train);
    let full = tempfile::tempdir().unwrap();
    ok(pretrain_cmd(&cfg, full.path(), false));
    let want = std::fs::read(full.path().join("model.safetensors")).unwrap();
    let total = batches_done(full.path());
    assert_eq!(total, 24);

    let part = tempfile::tempdir().unwrap();
    let out = part.path().to_path_buf();
    kill_when(pretrain_cmd(&cfg, &out, false), || {
        let b = batches_done(&out);
        b >= 2
    });
    assert!(batches_done(&out) < total, "finished before the kill");
    ok(pretrain_cmd(&cfg, &out, true));
    assert_eq!(batches_done(&out), total);
    assert!(
        std::fs::read(out.join("model.safetensors")).unwrap() == want,
        "the resumed weights differ from the uninterrupted run's"
    );
    // No temp file is left beside the checkpoint.
    for e in std::fs::read_dir(&out).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!name.contains(".tmp"), "{name} left behind");
    }
}

/// `adanav train` of the default model on `episodes`, 8 iterations of one episode x G = 2.
fn train_cmd(dir: &Path, episodes: &Path, out: &Path, resume: bool) -> Command {
    let cal = dir.join("calibration.json");
    std::fs::write(
        &cal,
        r#"{"tau0": 0.45, "percentile": 85.0, "episodes": 10, "skipped": 0,
            "interpolation": "linear", "statistic": "h_score", "spread": 0.03}"#,
    )
    .unwrap();
    let cfg = dir.join("train.toml");
    std::fs::write(
        &cfg,
        "iterations = 8\nepisodes_per_iteration = 1\ngroup_size = 2\ncheckpoint_every = 1\n\
         modes = { single = \"summary\" }\n[agent]\nmax_steps = 40\n",
    )
    .unwrap();
    let mut c = Command::new(BIN);
    c.args(["train", "--model", "embedded"])
        .arg("--episodes")
        .arg(episodes)
        .arg("--calibration")
        .arg(&cal)
        .arg("--config")
        .arg(&cfg)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    if resume {
        c.arg("--resume");
    }
    c
}

/// The training log without its timings.
fn train_log(out: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(out.join("train_log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("wall_ms");
            v
        })
        .collect()
}

#[test]
fn a_killed_training_resumes_to_the_same_block() {
    let (data, _) = dataset(2, 1);
    let train = data.path().join("r2r/train/train.json.gz");
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("full");
    ok(train_cmd(dir.path(), &train, &full, false));
    let want_log = train_log(&full);
    assert_eq!(want_log.len(), 8);
    let block = "uar-000008.safetensors";
    let want = std::fs::read(full.join(block)).unwrap();

    let part = dir.path().join("part");
    let log = part.join("train_log.jsonl");
    kill_when(train_cmd(dir.path(), &train, &part, false), || {
        lines(&log) >= 2
    });
    assert!(lines(&log) < 8, "finished before the kill");
    // Without --resume the run in the directory is refused.
    let o = train_cmd(dir.path(), &train, &part, false)
        .output()
        .unwrap();
    assert!(
        !o.status.success(),
        "a second start over a run was accepted"
    );
    ok(train_cmd(dir.path(), &train, &part, true));
    assert_eq!(train_log(&part), want_log);
    assert!(
        std::fs::read(part.join(block)).unwrap() == want,
        "the resumed UAR block differs from the uninterrupted run's"
    );
}

/// `adanav demo --retrain` of the committed vla-base on a tiny dataset in `root`.
fn demo_cmd(root: &Path, out: &str, resume: bool) -> Command {
    let mut c = Command::new(BIN);
    c.current_dir(root)
        .args(["demo", "--config", "demo.toml", "--out", out, "--retrain"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    if resume {
        c.arg("--resume");
    }
    c
}

/// The report's tables without timings (the per-episode wall times of each row).
fn tables(dir: &Path) -> serde_json::Value {
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap()).unwrap();
    let mut t = v["tables"].take();
    for table in t.as_array_mut().unwrap() {
        for row in table["rows"].as_array_mut().unwrap() {
            row.as_object_mut().unwrap().remove("wall_ms_per_episode");
        }
    }
    t
}

#[test]
fn a_killed_demo_resumes_to_the_same_report() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    ok({
        let mut c = Command::new(BIN);
        c.current_dir(root).args([
            "generate",
            "--out",
            "data",
            "--train",
            "2",
            "--val-seen",
            "2",
            "--val-unseen",
            "3",
            "--quiet",
        ]);
        c
    });
    let ckpt = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/vla-base");
    std::fs::write(
        root.join("demo.toml"),
        format!(
            "data = \"data\"\ncheckpoint = {:?}\ninstruction_spans = false\n\
             calibration_episodes = 2\ntrain_episodes = 2\neval_episodes = 3\nbatch = 3\n\
             max_steps = 40\ngif_max_frames = 4\n[train]\niterations = 3\n\
             episodes_per_iteration = 1\ngroup_size = 2\ncheckpoint_every = 1\n",
            ckpt.to_string_lossy()
        ),
    )
    .unwrap();
    ok(demo_cmd(root, "full", false));
    let want = tables(&root.join("full"));

    // Killed during the main arm's training, then resumed.
    let log = root.join("part/train/main/train_log.jsonl");
    kill_when(demo_cmd(root, "part", false), || lines(&log) >= 1);
    assert!(
        !root.join("part/results.json").exists(),
        "the demo finished before the kill"
    );
    ok(demo_cmd(root, "part", true));
    assert_eq!(tables(&root.join("part")), want);
}
