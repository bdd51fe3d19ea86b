//! The binary works from any directory, as an installed tool does: run outside the
//! repository with the default `--checkpoint`, `adanav eval --model embedded` loads the
//! checkpoint compiled into the binary (extracted once into the cache directory) and gives
//! the same records as with the repository's copy.

use std::path::Path;
use std::process::Command;

mod data;

fn eval(
    cwd: &Path,
    cache: &Path,
    episodes: &Path,
    out: &Path,
    checkpoint: Option<&Path>,
) -> String {
    let mut c = Command::new(env!("CARGO_BIN_EXE_adanav"));
    c.current_dir(cwd)
        .env("ADANAV_CACHE", cache)
        .env_remove("ADANAV_HOME")
        .args([
            "eval",
            "--model",
            "embedded",
            "--reasoning",
            "none",
            "--limit",
            "2",
        ])
        .arg("--episodes")
        .arg(episodes)
        .arg("--out")
        .arg(out);
    if let Some(p) = checkpoint {
        c.arg("--checkpoint").arg(p);
    }
    let o = c.output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(o.status.success(), "{text}");
    text
}

/// The records without their timings.
fn records(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("records.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("wall_ms");
            for s in v["steps"].as_array_mut().unwrap() {
                s.as_object_mut().unwrap().remove("model_ms");
            }
            v
        })
        .collect()
}

#[test]
fn the_default_checkpoint_loads_outside_the_repository() {
    let (_data, episodes) = data::dataset(0, 2);
    let elsewhere = tempfile::tempdir().unwrap();
    let cache = tempfile::tempdir().unwrap();
    let out = elsewhere.path().join("run");
    eval(elsewhere.path(), cache.path(), &episodes, &out, None);
    // Extracted once into the cache, named by the checkpoint and its digest.
    let dirs: Vec<_> = std::fs::read_dir(cache.path()).unwrap().collect();
    assert_eq!(dirs.len(), 1);
    let dir = dirs[0].as_ref().unwrap().path();
    assert!(dir
        .file_name()
        .unwrap()
        .to_string_lossy()
        .starts_with("vla-phase10-"));
    assert!(dir.join("config.json").is_file());
    // The same model as the repository's copy.
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let out2 = elsewhere.path().join("run-repo");
    eval(
        elsewhere.path(),
        cache.path(),
        &episodes,
        &out2,
        Some(&repo.join("models/vla-phase10")),
    );
    assert_eq!(records(&out), records(&out2));
    // A second run reuses the extracted copy.
    eval(
        elsewhere.path(),
        cache.path(),
        &episodes,
        &elsewhere.path().join("run3"),
        None,
    );
    assert_eq!(std::fs::read_dir(cache.path()).unwrap().count(), 1);
    // A checkpoint the user names is used as given: a missing one is an error naming it.
    let o = Command::new(env!("CARGO_BIN_EXE_adanav"))
        .current_dir(elsewhere.path())
        .env("ADANAV_CACHE", cache.path())
        .args([
            "eval",
            "--model",
            "embedded",
            "--limit",
            "1",
            "--checkpoint",
            "nowhere/ckpt",
        ])
        .arg("--episodes")
        .arg(&episodes)
        .arg("--out")
        .arg(elsewhere.path().join("run4"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("nowhere/ckpt"));
}

#[test]
fn the_demo_evaluates_the_committed_uar_blocks_outside_the_repository() {
    // A tiny dataset with the splits the demo reads (val_seen for tau0, val_unseen).
    let data = tempfile::tempdir().unwrap();
    let cfg = adanav_sim::dataset::DatasetConfig {
        train_episodes: 1,
        val_seen_episodes: 1,
        val_unseen_episodes: 2,
        train_houses: 1,
        val_unseen_houses: 1,
        ..adanav_sim::dataset::DatasetConfig::default()
    };
    adanav_sim::dataset::generate_dataset(&cfg, data.path(), &|_| {}).unwrap();
    let elsewhere = tempfile::tempdir().unwrap();
    let cache = tempfile::tempdir().unwrap();
    let config = elsewhere.path().join("demo.toml");
    std::fs::write(
        &config,
        format!(
            "data = {:?}\ncalibration_episodes = 1\neval_episodes = 2\nmax_steps = 30\ngif_max_frames = 4\n",
            data.path().to_string_lossy()
        ),
    )
    .unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_adanav"))
        .current_dir(elsewhere.path())
        .env("ADANAV_CACHE", cache.path())
        .env_remove("ADANAV_HOME")
        .args(["demo", "--config", "demo.toml", "--out", "report"])
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(o.status.success(), "{text}");
    // The blocks came from the binary (no training arm ran) and are the committed ones.
    let report = elsewhere.path().join("report");
    assert!(!report.join("train").exists(), "a UAR block was trained");
    let uar = std::fs::read_dir(cache.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("uar-phase10-")
        })
        .expect("the committed UAR blocks were not extracted");
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/uar-phase10");
    for f in [
        "main/uar-000050.safetensors",
        "rl_only/checkpoint.json",
        "provenance.json",
    ] {
        assert_eq!(
            std::fs::read(uar.join(f)).unwrap(),
            std::fs::read(repo.join(f)).unwrap(),
            "{f}"
        );
    }
    let md = std::fs::read_to_string(report.join("results.md")).unwrap();
    assert!(md.contains("the committed `models/uar-phase10`"), "{md}");
}
