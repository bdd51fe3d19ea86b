//! The whole pipeline at toy size through the binary: generate a tiny dataset, pretrain a
//! tiny embedded model for two batches, run `adanav demo` on it, check that every report
//! file exists and every table row is finite, then `--resume` the finished study and get
//! the same results (every stage reused, same numbers).

use std::path::Path;
use std::process::Command;

fn adanav(args: &[&str], cwd: &Path) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_adanav"))
        .args(args)
        .current_dir(cwd)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "adanav {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

const PRETRAIN: &str = r#"
episodes = "data/r2r/train/train.json.gz"
max_episodes = 4
epochs = 1
trajectories_per_batch = 2
action_samples = 4
reason_samples = 2
warmup_batches = 1
[model]
image_width = 32
image_height = 32
patch = 8
patch_dims = [8, 8]
d_model = 16
n_layers = 2
n_heads = 2
mlp_ratio = 2
max_seq = 512
action_history = 2
reason_history = 4
max_reason_tokens = 12
"#;

const DEMO: &str = r#"
data = "data"
checkpoint = "ckpt"
calibration_episodes = 3
train_episodes = 2
eval_episodes = 3
batch = 3
max_steps = 40
gif_max_frames = 8
heldout_every = 1
heldout_episodes = 2
[train]
iterations = 2
episodes_per_iteration = 1
group_size = 2
checkpoint_every = 1
[train.prior]
units = "spread"
delta = 1.0
sigma = 0.75
[ablate]
percentiles = [85.0]
deltas = [1.0]
sigmas = [0.75, 1.5]
modes = false
data_scales = [0.5]
prior_units = true
cross_dataset_episodes = 2
[ablate.frontier]
intervals = [2, 5]
budgets = [1.0]
budget_episodes = 2
"#;

#[test]
fn demo_pipeline_writes_a_complete_report_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    adanav(
        &[
            "generate",
            "--out",
            "data",
            "--train",
            "4",
            "--val-seen",
            "3",
            "--val-unseen",
            "3",
            "--quiet",
        ],
        root,
    );
    std::fs::write(root.join("pretrain.toml"), PRETRAIN).unwrap();
    adanav(
        &["pretrain", "--config", "pretrain.toml", "--out", "ckpt"],
        root,
    );
    for f in [
        "model.safetensors",
        "config.json",
        "tokenizer.json",
        "pretrain_log.jsonl",
    ] {
        assert!(
            root.join("ckpt").join(f).is_file(),
            "checkpoint file {f} missing"
        );
    }
    // The pretraining benchmark on the same config: 2 batches (1 warm-up, 1 measured).
    adanav(
        &[
            "bench-pretrain",
            "--config",
            "pretrain.toml",
            "--max-episodes",
            "4",
            "--warmup",
            "1",
            "--batches",
            "1",
            "--json",
            "bench.json",
        ],
        root,
    );
    let bench: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("bench.json")).unwrap()).unwrap();
    let st = &bench["stages"];
    assert_eq!(st["batches"], 1, "{bench}");
    assert!(bench["examples_per_s"].as_f64().unwrap() > 0.0, "{bench}");
    let (pos, real) = (
        st["positions"].as_u64().unwrap(),
        st["real_positions"].as_u64().unwrap(),
    );
    assert!(real > 0 && real <= pos, "{bench}");
    assert!(st["backward_s"].as_f64().unwrap() > 0.0, "{bench}");
    // Asking for more batches than the data gives is an error naming the flag.
    let more = Command::new(env!("CARGO_BIN_EXE_adanav"))
        .args([
            "bench-pretrain",
            "--config",
            "pretrain.toml",
            "--max-episodes",
            "4",
        ])
        .current_dir(root)
        .output()
        .unwrap();
    assert!(!more.status.success());
    assert!(String::from_utf8_lossy(&more.stderr).contains("--max-episodes"));
    std::fs::write(root.join("demo.toml"), DEMO).unwrap();
    // --retrain: the committed UAR blocks belong to the committed model, not this one.
    adanav(
        &[
            "demo",
            "--config",
            "demo.toml",
            "--out",
            "report",
            "--retrain",
        ],
        root,
    );
    let report = root.join("report");
    for f in [
        "results.md",
        "results.json",
        "study.json",
        "episode.gif",
        "plots/entropy_by_step.png",
        "plots/reasoning_histogram.png",
        "plots/mode_by_step.png",
        "plots/hard_share.png",
        "calibration/p85_calibration.json",
        "train/main/checkpoint.json",
        // w/o HP is its own arm, trained without the prior.
        "train/rl_only/checkpoint.json",
        "plots/heldout_main.png",
        "plots/heldout_rl_only.png",
    ] {
        assert!(report.join(f).is_file(), "{f} missing");
    }
    // The held-out curve: one point per iteration, on val_seen, with its interval.
    let curve = std::fs::read_to_string(report.join("train/main/heldout.jsonl")).unwrap();
    let points: Vec<serde_json::Value> = curve
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(points.len(), 2, "{curve}");
    for (i, p) in points.iter().enumerate() {
        assert_eq!(p["iteration"], i + 1);
        assert_eq!(p["episodes"], 2);
        let (lo, sr, hi) = (
            p["sr_lo"].as_f64().unwrap(),
            p["sr"].as_f64().unwrap(),
            p["sr_hi"].as_f64().unwrap(),
        );
        assert!(
            lo <= sr && sr <= hi && (0.0..=1.0).contains(&lo) && hi <= 1.0,
            "{p}"
        );
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("results.json")).unwrap())
            .unwrap();
    let main = json["tables"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["id"] == "main")
        .expect("main table");
    let rows = main["rows"].as_array().unwrap();
    let names: Vec<&str> = rows.iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "base",
            "always",
            "interval-5",
            "random",
            "w/o RL",
            "w/o HP",
            "AdaNav"
        ]
    );
    for r in rows {
        assert_eq!(r["episodes"], 3, "{r}");
        for k in [
            "ne",
            "os",
            "sr",
            "spl",
            "ndtw",
            "reasoning_calls_per_episode",
            "reasoning_tokens_per_episode",
            "decision_steps_per_episode",
            "wall_ms_per_episode",
        ] {
            let v = r[k].as_f64().unwrap_or(f64::NAN);
            assert!(v.is_finite(), "{} {k} = {}", r["name"], r[k]);
        }
    }
    // Reasoning variants reason, the base does not.
    let calls = |name: &str| {
        rows.iter().find(|r| r["name"] == name).unwrap()["reasoning_calls_per_episode"]
            .as_f64()
            .unwrap()
    };
    assert_eq!(calls("base"), 0.0);
    assert!(calls("always") > 0.0);
    let md = std::fs::read_to_string(report.join("results.md")).unwrap();
    assert!(md.contains("| AdaNav |") && md.contains("AdaNav SR vs base"));
    // Resuming a finished study reuses every stage and gives the same numbers.
    adanav(
        &[
            "demo",
            "--config",
            "demo.toml",
            "--out",
            "report",
            "--resume",
            "--retrain",
        ],
        root,
    );
    let again: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("results.json")).unwrap())
            .unwrap();
    assert_eq!(again["tables"], json["tables"]);
    // Without --resume the existing study is refused.
    let out = Command::new(env!("CARGO_BIN_EXE_adanav"))
        .args([
            "demo",
            "--config",
            "demo.toml",
            "--out",
            "report",
            "--retrain",
        ])
        .current_dir(root)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--resume"));

    // ablate extends the same report: every table, each row paired against the base.
    adanav(
        &[
            "ablate",
            "--config",
            "demo.toml",
            "--out",
            "report",
            "--resume",
            "--retrain",
        ],
        root,
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("results.json")).unwrap())
            .unwrap();
    let tables = json["tables"].as_array().unwrap();
    for id in [
        "main",
        "tau_delta",
        "sigma",
        "prior_units",
        "data_scale",
        "cross_dataset",
        "frontier",
    ] {
        let t = tables
            .iter()
            .find(|t| t["id"] == id)
            .unwrap_or_else(|| panic!("no table {id}"));
        assert!(
            !t["paired"].as_array().unwrap().is_empty(),
            "{id}: no paired rows"
        );
    }
    let scale = tables.iter().find(|t| t["id"] == "data_scale").unwrap();
    let names: Vec<&str> = scale["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["data_1", "data_2"]);
    // The frontier: the intervals (interval-5 is the main table's), always, the prior,
    // AdaNav at its argmax and at the budget, the random trigger at that row's rate, with
    // the budget's threshold chosen on val_seen and the plot drawn.
    let frontier = tables.iter().find(|t| t["id"] == "frontier").unwrap();
    let names: Vec<&str> = frontier["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    for want in [
        "base",
        "interval-2",
        "interval-5",
        "always",
        "random-b1",
        "w/o RL",
        "AdaNav-b1",
        "AdaNav",
    ] {
        assert!(names.contains(&want), "frontier rows {names:?} lack {want}");
    }
    let budget: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(report.join("eval/AdaNav-b1/budget.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(budget["episodes"], 2, "{budget}");
    assert_eq!(budget["probes"].as_array().unwrap().len(), 10, "{budget}");
    assert!(report.join("plots/frontier.png").is_file());
    assert!(json["plots"]
        .as_array()
        .unwrap()
        .iter()
        .any(|p| p["file"] == "plots/frontier.png"));
    // sigma 0.75 spreads is the main run's: reused, not trained again.
    assert!(!report.join("train/sigma0.75").exists());
    assert!(report.join("train/sigma1.5").exists() && report.join("train/prior_nats").exists());

    // Branch credit with a reasoner of known value (oracle texts, half of them replaced by
    // the model's own), then that block at a calls budget chosen on val_seen.
    std::fs::write(root.join("branch.toml"), BRANCH).unwrap();
    let cal = "report/calibration/p85_calibration.json";
    let train_args = [
        "train",
        "--model",
        "embedded",
        "--checkpoint",
        "ckpt",
        "--episodes",
        "data/r2r/train/train.json.gz",
        "--calibration",
        cal,
        "--config",
        "branch.toml",
        "--reasoning-text",
        "oracle:0.5",
        "--out",
        "branch",
    ];
    adanav(&train_args, root);
    let log = std::fs::read_to_string(root.join("branch/train_log.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = log
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2, "{log}");
    assert!(
        lines.iter().all(|l| l["branches"].as_u64().unwrap() > 0),
        "{log}"
    );
    assert_eq!(
        std::fs::read_to_string(root.join("branch/reasoning_text.txt")).unwrap(),
        "oracle:0.5\n"
    );
    let budget_args = [
        "eval",
        "--model",
        "embedded",
        "--checkpoint",
        "ckpt",
        "--data",
        "data",
        "--split",
        "val_unseen",
        "--reasoning",
        "adanav",
        "--uar",
        "branch",
        "--reasoning-text",
        "oracle:0.5",
        "--budget",
        "1",
        "--budget-episodes",
        "3",
        "--out",
        "budget",
    ];
    adanav(&budget_args, root);
    let point: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("budget/budget.json")).unwrap())
            .unwrap();
    assert_eq!(point["budget"], 1.0, "{point}");
    assert_eq!(point["episodes"], 3, "{point}");
    assert_eq!(point["probes"].as_array().unwrap().len(), 10, "{point}");
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("budget/run.json")).unwrap())
            .unwrap();
    assert_eq!(run["model"]["reasoning_text"], "oracle:0.5", "{run}");
    assert_eq!(run["policy"]["threshold"], point["threshold"], "{run}");
    // A bad dial is refused naming the values.
    let bad = Command::new(env!("CARGO_BIN_EXE_adanav"))
        .args([
            "eval",
            "--model",
            "embedded",
            "--reasoning-text",
            "oracle:2",
            "--out",
            "x",
        ])
        .current_dir(root)
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("oracle:Q"));

    // The study with a reasoner of known value: trained and evaluated with the oracle's
    // texts, every run marked so, the report's title saying it.
    adanav(
        &[
            "demo",
            "--config",
            "demo.toml",
            "--out",
            "oracle_report",
            "--retrain",
            "--reasoning-text",
            "oracle:0.5",
        ],
        root,
    );
    let oracle = root.join("oracle_report");
    assert_eq!(
        std::fs::read_to_string(oracle.join("train/main/reasoning_text.txt")).unwrap(),
        "oracle:0.5\n"
    );
    let run: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(oracle.join("eval/always/run.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(run["model"]["reasoning_text"], "oracle:0.5", "{run}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(oracle.join("results.json")).unwrap())
            .unwrap();
    assert!(
        json["title"]
            .as_str()
            .unwrap()
            .contains("privileged ground truth"),
        "{}",
        json["title"]
    );
    assert_eq!(json["config"]["study"]["reasoning_text"], "oracle:0.5");
    // The base row reasons with no text: oracle or not, it takes the same steps.
    let base = |d: &Path| -> Vec<Vec<(f64, f64, f64)>> {
        std::fs::read_to_string(d.join("eval/base/records.jsonl"))
            .unwrap()
            .lines()
            .map(|l| {
                let r: serde_json::Value = serde_json::from_str(l).unwrap();
                r["steps"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|s| {
                        let p = &s["position"];
                        let f = |i: usize| p[i].as_f64().unwrap();
                        (f(0), f(2), s["heading"].as_f64().unwrap())
                    })
                    .collect()
            })
            .collect()
    };
    assert_eq!(base(&oracle), base(&report));
}

/// Two iterations of branch credit on the toy pipeline's checkpoint.
const BRANCH: &str = r#"
iterations = 2
episodes_per_iteration = 2
group_size = 1
checkpoint_every = 1
credit = "branch"

[branch]
decisions_per_rollout = 2
history_only = true

[reward]
beta = 1.0
reference = "zero"
cost_weight = 0.0
call_cost = 0.3
success_bonus = 5.0
success_distance = 3.0

[agent]
max_steps = 40

[agent.history]
progress_features = true
"#;
