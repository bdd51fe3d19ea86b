//! Bad files given to `adanav eval`: a truncated or corrupted safetensors file, a
//! config.json of another architecture, a tokenizer.json that does not match the weights,
//! an episodes file with a NaN or a missing field, a calibration.json of another model (to
//! eval and train). Each is exit code 2 with an error that
//! names the file (and the field where there is one), and nothing in the output directory
//! is overwritten.

use std::path::{Path, PathBuf};
use std::process::Command;

mod data;

const BIN: &str = env!("CARGO_BIN_EXE_adanav");

fn repo_checkpoint() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/vla-base")
}

/// A copy of the default checkpoint to damage.
fn checkpoint_copy() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for f in ["model.safetensors", "config.json", "tokenizer.json"] {
        std::fs::copy(repo_checkpoint().join(f), dir.path().join(f)).unwrap();
    }
    dir
}

fn episodes() -> (tempfile::TempDir, PathBuf) {
    data::dataset(0, 2)
}

/// Runs `adanav eval` into `out`, which already holds a records file; returns the error
/// text after checking the exit code and that the records file is untouched.
fn failing_eval(checkpoint: &Path, episodes: &Path, out: &Path) -> String {
    std::fs::create_dir_all(out).unwrap();
    let rec = out.join("records.jsonl");
    std::fs::write(&rec, "").unwrap();
    let o = Command::new(BIN)
        .args(["eval", "--model", "embedded", "--limit", "1"])
        .arg("--checkpoint")
        .arg(checkpoint)
        .arg("--episodes")
        .arg(episodes)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert_eq!(
        std::fs::read(&rec).unwrap(),
        b"",
        "records.jsonl was written"
    );
    e
}

#[test]
fn damaged_checkpoints_are_named_errors() {
    let (_d, eps) = episodes();
    let out = tempfile::tempdir().unwrap();
    // Truncated weights.
    let ck = checkpoint_copy();
    let w = ck.path().join("model.safetensors");
    let bytes = std::fs::read(&w).unwrap();
    std::fs::write(&w, &bytes[..bytes.len() / 3]).unwrap();
    let e = failing_eval(ck.path(), &eps, &out.path().join("a"));
    assert!(e.contains("model.safetensors"), "{e}");
    // Corrupted header.
    let mut bad = bytes.clone();
    for b in bad.iter_mut().skip(8).take(64) {
        *b = b'!';
    }
    std::fs::write(&w, &bad).unwrap();
    let e = failing_eval(ck.path(), &eps, &out.path().join("b"));
    assert!(e.contains("model.safetensors"), "{e}");
    // A config.json of another architecture: the weights do not fit it.
    let ck = checkpoint_copy();
    let c = ck.path().join("config.json");
    let mut cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&c).unwrap()).unwrap();
    cfg["model"]["d_model"] = serde_json::json!(48);
    std::fs::write(&c, cfg.to_string()).unwrap();
    let e = failing_eval(ck.path(), &eps, &out.path().join("c"));
    assert!(
        e.contains("model.safetensors") && e.contains("config.json"),
        "{e}"
    );
    // A config.json with a bad field value.
    cfg["model"]["d_model"] = serde_json::json!(97);
    std::fs::write(&c, cfg.to_string()).unwrap();
    let e = failing_eval(ck.path(), &eps, &out.path().join("d"));
    assert!(e.contains("d_model"), "{e}");
    // A tokenizer.json of another vocabulary: the embedding table does not fit it.
    let ck = checkpoint_copy();
    let t = ck.path().join("tokenizer.json");
    let mut tok: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&t).unwrap()).unwrap();
    let vocab = tok["model"]["vocab"].as_object_mut().unwrap();
    vocab.insert("zzextraword".into(), serde_json::json!(vocab.len()));
    std::fs::write(&t, tok.to_string()).unwrap();
    let e = failing_eval(ck.path(), &eps, &out.path().join("e"));
    assert!(e.contains("tok_emb") && e.contains("tokenizer.json"), "{e}");
    // Not a tokenizer at all.
    std::fs::write(&t, "{\"version\": 3").unwrap();
    let e = failing_eval(ck.path(), &eps, &out.path().join("f"));
    assert!(e.contains("tokenizer.json"), "{e}");
}

#[test]
fn bad_episode_files_are_named_errors() {
    let (_d, eps) = episodes();
    let text = String::from_utf8(adanav_sim::episode::read_maybe_gz(&eps).unwrap()).unwrap();
    let out = tempfile::tempdir().unwrap();
    let dir = tempfile::tempdir().unwrap();
    // A NaN coordinate (Python's json.dump spelling) and a missing field (`goals`; a
    // missing `reference_path` is allowed, as in VLN-CE's test split).
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["episodes"][0]["start_position"] = serde_json::json!([f64::MAX, 0.0, 1e308]);
    let nan = v.to_string().replacen(&format!("{}", f64::MAX), "NaN", 1);
    let p = dir.path().join("nan.json");
    std::fs::write(&p, nan).unwrap();
    let e = failing_eval(&repo_checkpoint(), &p, &out.path().join("a"));
    assert!(e.contains("nan.json"), "{e}");
    // Resuming cannot mend a bad input: the error does not suggest it.
    assert!(!e.contains("--resume"), "{e}");
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["episodes"][0].as_object_mut().unwrap().remove("goals");
    let p = dir.path().join("missing.json");
    std::fs::write(&p, v.to_string()).unwrap();
    let e = failing_eval(&repo_checkpoint(), &p, &out.path().join("b"));
    assert!(e.contains("missing.json") && e.contains("goals"), "{e}");
    assert!(!e.contains("--resume"), "{e}");
}

#[test]
fn a_calibration_of_another_model_is_a_named_error() {
    let (_d, eps) = episodes();
    let dir = tempfile::tempdir().unwrap();
    let cal = dir.path().join("calibration.json");
    std::fs::write(
        &cal,
        r#"{"tau0": 0.5, "percentile": 85.0, "episodes": 10, "skipped": 0,
            "interpolation": "linear", "statistic": "h_score", "spread": 0.03,
            "model": {"kind": "embedded", "weights": "0123456789abcdef", "config": "0"}}"#,
    )
    .unwrap();
    let run = |cmd: &[&str], out: &Path| {
        std::fs::create_dir_all(out).unwrap();
        let o = Command::new(BIN)
            .args(cmd)
            .arg("--calibration")
            .arg(&cal)
            .arg("--episodes")
            .arg(&eps)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&o.stderr).into_owned();
        assert_eq!(o.status.code(), Some(2), "{cmd:?}: {e}");
        assert!(
            e.contains(&*cal.to_string_lossy()) && e.contains("field `model`"),
            "{cmd:?}: {e}"
        );
        // Nothing but the directory lock.
        let written: Vec<String> = std::fs::read_dir(out)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n != ".adanav.lock")
            .collect();
        assert!(written.is_empty(), "{cmd:?} wrote {written:?} into --out");
    };
    run(
        &[
            "eval",
            "--model",
            "embedded",
            "--reasoning",
            "prior",
            "--limit",
            "1",
        ],
        &dir.path().join("eval"),
    );
    run(
        &["train", "--model", "embedded", "--iterations", "1"],
        &dir.path().join("train"),
    );
}

/// Flags that name nothing usable: each error says what is wrong and what to do.
#[test]
fn missing_inputs_and_bad_triggers_are_errors_that_say_what_to_do() {
    let dir = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| -> String {
        let o = Command::new(BIN)
            .args(args)
            .current_dir(dir.path())
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    // A missing --episodes file is named as such, without the dataset advice.
    let e = run(&[
        "eval",
        "--model",
        "embedded",
        "--episodes",
        "nope.json.gz",
        "--out",
        "o1",
    ]);
    assert!(e.contains("--episodes nope.json.gz: no such file"), "{e}");
    assert!(!e.contains("generate"), "{e}");
    // A missing split lists the splits the dataset has.
    let (data, eps) = episodes();
    let eps = eps.to_string_lossy().into_owned();
    let data_dir = data.path().to_string_lossy().into_owned();
    let e = run(&[
        "eval", "--model", "embedded", "--data", &data_dir, "--split", "val_sen", "--out", "o2",
    ]);
    assert!(
        e.contains("--split val_sen") && e.contains("val_unseen"),
        "{e}"
    );
    // A missing records file is named, not "none of the 0 episodes".
    let e = run(&["calibrate", "--records", "nope.jsonl", "--out", "o3"]);
    assert!(e.contains("--records nope.jsonl: no such file"), "{e}");
    // A bad --reasoning names every value, the scoring triggers too.
    let e = run(&[
        "eval",
        "--model",
        "embedded",
        "--episodes",
        &eps,
        "--reasoning",
        "sometimes",
        "--out",
        "o4",
    ]);
    for v in [
        "none", "always", "every-N", "random-P", "prior", "learned", "adanav",
    ] {
        assert!(e.contains(v), "{v} missing: {e}");
    }
    // Nothing is left behind by runs that could not start, not even a lock file (o4 took
    // the lock before its trigger was refused).
    for o in ["o1", "o2", "o3", "o4"] {
        assert!(!dir.path().join(o).exists(), "{o} was left behind");
    }
}
