//! The run identity (`run.json`): what produced a run's records, written when the run starts
//! and compared on `--resume`, versioned so that a new setting with a default keeps older
//! runs resumable.

use std::path::Path;

use adanav_model::sim_env::SimEnvConfig;

use crate::error::{file_err, EvalRunError};
use crate::options::EvalOptions;
use crate::progress::EvalProgress;

/// File in the output directory naming what produced its records.
pub const RUN_FILE: &str = "run.json";

/// Version of the run identity written to [`RUN_FILE`]. Version 1 (no `version` key) held
/// the simulator settings as one debug string, so any new field broke every resume; version
/// 2 holds them field by field, and a field missing from an older file counts as its
/// default, so a setting added with a default keeps old runs resumable.
pub const RUN_IDENTITY_VERSION: u64 = 2;

/// What produced a run's records: the model, the trigger (with the UAR block's weights
/// digest), the modes, seed, fallback, simulator settings and episodes file. Written to
/// [`RUN_FILE`] when a run starts and compared on `--resume`, so records of one model or
/// trigger are never continued, or scored, with another's. `limit` and `batch` are not
/// part of it: a run may be extended or continued with another batch size.
pub fn run_identity(opts: &EvalOptions) -> Result<serde_json::Value, EvalRunError> {
    identity_v2(identity_common(opts)?, opts)
}

/// Version 2 over the shared fields.
fn identity_v2(
    mut v: serde_json::Value,
    opts: &EvalOptions,
) -> Result<serde_json::Value, EvalRunError> {
    v["version"] = serde_json::json!(RUN_IDENTITY_VERSION);
    v["sim"] = serde_json::to_value(opts.agent.sim).map_err(|e| file_err(&opts.out, e))?;
    Ok(v)
}

/// The identity as version 1 wrote it (the simulator settings as a debug string): runs
/// started before version 2 are checked against it on resume.
fn identity_v1(mut v: serde_json::Value, opts: &EvalOptions) -> serde_json::Value {
    v["sim"] = serde_json::json!(format!("{:?}", opts.agent.sim));
    v
}

/// The fields every version shares.
fn identity_common(opts: &EvalOptions) -> Result<serde_json::Value, EvalRunError> {
    let policy = match &opts.agent.policy {
        None => serde_json::Value::Null,
        Some(p) => {
            let uar = match &p.uar {
                None => None,
                Some(u) => Some(
                    adanav_model::digest::tensors_digest(&u.tensors())
                        .map_err(|e| file_err(&opts.out, format!("UAR digest: {e}")))?,
                ),
            };
            let mut v = serde_json::json!({
                "kind": format!("{:?}", p.kind),
                "lambda": p.lambda,
                "prior": format!("{:?}", p.prior),
                "uar": uar,
            });
            // Written only when not the defaults, so that earlier runs' identities stand.
            if let Some(t) = p.threshold {
                v["threshold"] = serde_json::json!(t);
            }
            if p.history != adanav::HistoryConfig::default() {
                v["history"] = serde_json::json!(format!("{:?}", p.history));
            }
            v
        }
    };
    // The file's content, not its spelling: a resumed run may name it by another path.
    let episodes = std::fs::read(&opts.episodes)
        .map(|b| {
            let mut d = adanav_model::digest::Digest::default();
            d.update(&b);
            d.hex()
        })
        .map_err(|e| file_err(&opts.episodes, e))?;
    Ok(serde_json::json!({
        "model": opts.model_id,
        "episodes_digest": episodes,
        "reasoning": format!("{:?}", opts.agent.reasoning),
        "modes": format!("{:?}", opts.agent.modes),
        "seed": opts.agent.seed,
        "parse_fallback": format!("{:?}", opts.agent.parse_fallback),
        "policy": policy,
    }))
}

/// An older file's simulator settings with every field it lacks at its default (a setting
/// added since it was written).
fn with_sim_defaults(old: &mut serde_json::Value) {
    fn fill(old: &mut serde_json::Value, default: &serde_json::Value) {
        if let (Some(o), Some(d)) = (old.as_object_mut(), default.as_object()) {
            for (k, dv) in d {
                match o.get_mut(k) {
                    Some(ov) => fill(ov, dv),
                    None => {
                        o.insert(k.clone(), dv.clone());
                    }
                }
            }
        }
    }
    if let (Some(sim), Ok(default)) = (
        old.get_mut("sim"),
        serde_json::to_value(SimEnvConfig::default()),
    ) {
        fill(sim, &default);
    }
}

/// Checks `dir`'s [`RUN_FILE`] against the run's identity before records are added, or
/// writes it when the run is new. Errors name the fields that differ.
pub(crate) fn check_run_identity(
    dir: &Path,
    opts: &EvalOptions,
    have_records: bool,
    mut progress: impl FnMut(&EvalProgress),
) -> Result<(), EvalRunError> {
    let path = dir.join(RUN_FILE);
    // The episodes file and the UAR weights are digested once, for either version.
    let common = identity_common(opts)?;
    let identity = identity_v2(common.clone(), opts)?;
    if have_records {
        match std::fs::read_to_string(&path) {
            Ok(text) => {
                let mut old: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
                    file_err(
                        &path,
                        format!("unreadable ({e}): delete it to resume anyway"),
                    )
                })?;
                let want = match old.get("version").and_then(|v| v.as_u64()) {
                    None => identity_v1(common, opts),
                    Some(RUN_IDENTITY_VERSION) => {
                        with_sim_defaults(&mut old);
                        identity
                    }
                    Some(v) => {
                        return Err(file_err(
                            &path,
                            format!(
                                "run identity version {v}, written by a newer adanav (this one writes {RUN_IDENTITY_VERSION}): resume with that version"
                            ),
                        ))
                    }
                };
                if old != want {
                    let keys: Vec<String> = match (old.as_object(), want.as_object()) {
                        (Some(a), Some(b)) => b
                            .iter()
                            .filter(|(k, v)| a.get(*k) != Some(*v))
                            .map(|(k, _)| k.clone())
                            .chain(a.keys().filter(|k| !b.contains_key(*k)).cloned())
                            .collect(),
                        _ => vec!["(whole file)".to_string()],
                    };
                    return Err(file_err(
                        &path,
                        format!(
                            "the records here were produced by another run ({} differ{}): \
                             choose another --out, or delete the directory to start over",
                            keys.join(", "),
                            if keys.len() == 1 { "s" } else { "" }
                        ),
                    ));
                }
                // An older file stays as written: the records are still that run's.
                return Ok(());
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                // Records from before run identities were written: resume unchecked.
                progress(&EvalProgress::Note(format!(
                    "{} is missing (records from an older version): resuming unchecked",
                    path.display()
                )));
            }
            Err(e) => return Err(file_err(&path, e)),
        }
    }
    let json = serde_json::to_string_pretty(&identity).map_err(|e| file_err(&path, e))?;
    adanav_sim::write_atomic(&path, json.as_bytes()).map_err(|e| file_err(&path, e))
}
