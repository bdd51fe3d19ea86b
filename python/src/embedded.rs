//! The embedded model from Python: `adanav eval --model embedded` in-process (what the
//! Ray actors run on their shards), the default checkpoint compiled into the extension,
//! and the episodes-file subsets that shards are.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use adanav_run::oracle_reasoning::{OracleEnvSource, OracleReasoner, ReasoningText};
use adanav_run::{run_eval, run_eval_in, AgentSpec, EvalOptions, StepThroughput};
use adanav_vla::EmbeddedModel;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::err;

/// The committed default checkpoint's files, `models/vla-phase10` (as the CLI compiles them in).
const EMBEDDED: &[(&str, &[u8])] = &[
    (
        "model.safetensors",
        include_bytes!("../../models/vla-phase10/model.safetensors"),
    ),
    (
        "tokenizer.json",
        include_bytes!("../../models/vla-phase10/tokenizer.json"),
    ),
    // Last: a directory whose extraction was interrupted has no config and does not load.
    (
        "config.json",
        include_bytes!("../../models/vla-phase10/config.json"),
    ),
];

/// Where the compiled-in default checkpoint is extracted: `$ADANAV_CACHE`, else
/// `$XDG_CACHE_HOME/adanav`, else `~/.cache/adanav`, in a directory named by its digest
/// (the CLI's cache, so both share one copy).
#[pyfunction]
fn default_checkpoint() -> PyResult<PathBuf> {
    let env = |k: &str| {
        std::env::var_os(k)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    let root = env("ADANAV_CACHE")
        .or_else(|| env("XDG_CACHE_HOME").map(|p| p.join("adanav")))
        .or_else(|| env("HOME").map(|h| h.join(".cache").join("adanav")))
        .unwrap_or_else(|| std::env::temp_dir().join("adanav-cache"));
    let mut d = adanav_model::digest::Digest::default();
    for (name, bytes) in EMBEDDED {
        d.update(name.as_bytes());
        d.update(bytes);
    }
    let dir = root.join(format!("vla-phase10-{}", d.hex()));
    if dir.join("config.json").is_file() {
        return Ok(dir);
    }
    for (file, bytes) in EMBEDDED {
        let path = dir.join(file);
        std::fs::create_dir_all(&dir).map_err(|e| {
            err(format!(
                "creating {} (set ADANAV_CACHE): {e}",
                dir.display()
            ))
        })?;
        adanav_sim::write_atomic(&path, bytes).map_err(|e| {
            err(format!(
                "writing {} (set ADANAV_CACHE): {e}",
                path.display()
            ))
        })?;
    }
    Ok(dir)
}

pub(crate) fn load(checkpoint: Option<PathBuf>) -> PyResult<EmbeddedModel> {
    // As the CLI's main does: candle's kernels on one thread, parallelism from whole slots
    // (`ADANAV_SLOT_THREADS`), which is faster on few cores (see the function).
    adanav_vla::configure_inference_threads();
    let dir = match checkpoint {
        Some(p) => p,
        None => default_checkpoint()?,
    };
    EmbeddedModel::from_checkpoint(&dir)
        .map_err(|e| err(format!("loading the embedded model {}: {e}", dir.display())))
}

/// `adanav eval --model embedded` in this process (the GIL released while it runs):
/// records.jsonl, run.json, metrics.json and throughput.json in `out`. Returns the
/// summary as JSON text.
#[pyfunction]
#[pyo3(signature = (episodes, out, checkpoint=None, gt=None, reasoning="none", uar=None, calibration=None, modes=None, limit=None, batch=8, resume=false, seed=0, instruction_spans=true, reasoning_text="model"))]
#[allow(clippy::too_many_arguments)]
fn evaluate_embedded(
    py: Python<'_>,
    episodes: PathBuf,
    out: PathBuf,
    checkpoint: Option<PathBuf>,
    gt: Option<PathBuf>,
    reasoning: &str,
    uar: Option<PathBuf>,
    calibration: Option<PathBuf>,
    modes: Option<&str>,
    limit: Option<usize>,
    batch: usize,
    resume: bool,
    seed: u64,
    instruction_spans: bool,
    reasoning_text: &str,
) -> PyResult<String> {
    let text: ReasoningText = reasoning_text
        .parse()
        .map_err(|e| PyValueError::new_err(format!("reasoning_text: {e}")))?;
    let mut model = load(checkpoint)?;
    // The CLI's default pairing: the summary mode and instruction-span decoding.
    model.set_generation(adanav_vla::GenerationConfig {
        instruction_spans,
        ..adanav_vla::GenerationConfig::default()
    });
    let modes = modes.unwrap_or("summary");
    let (reasoning, policy, modes) = crate::policy::resolve(
        reasoning,
        uar.as_deref(),
        calibration.as_deref(),
        crate::policy::modes_named(modes)?,
    )?;
    let agent = AgentSpec {
        seed,
        sim: model.sim_config(),
        ..AgentSpec::new(reasoning, modes, policy)
    };
    let opts = EvalOptions {
        gt,
        limit,
        batch,
        resume,
        ..EvalOptions::new(episodes, out.clone(), agent, model.identity().map_err(err)?)
    };
    let progress = |p: &adanav_run::EvalProgress| eprintln!("{p}");
    let summary = match text {
        ReasoningText::Model => py.allow_threads(|| run_eval(&mut model, &opts, progress)),
        ReasoningText::Oracle { corrupt } => {
            // The oracle's texts are privileged ground truth: the run identity says so, as
            // `adanav eval --reasoning-text` does.
            let opts = EvalOptions {
                model_id: text.mark_model_id(opts.model_id.clone()),
                ..opts.clone()
            };
            let mut oracle = OracleReasoner::with_corruption(&mut model, corrupt);
            py.allow_threads(|| run_eval_in(&mut oracle, &opts, progress, OracleEnvSource::new))
        }
    }
    .map_err(err)?;
    let records = adanav_run::read_records(&out.join("records.jsonl")).map_err(err)?;
    let mut t = StepThroughput::from_records(&records, summary.wall_s);
    t.slot_occupancy = Some(summary.slot_occupancy);
    let metrics = match &summary.report {
        Some(r) => serde_json::from_str::<serde_json::Value>(&r.metrics_json().map_err(err)?)
            .map_err(err)?,
        None => serde_json::Value::Null,
    };
    if summary.skipped == 0 {
        let json = serde_json::to_string_pretty(&t).map_err(err)?;
        let path = out.join("throughput.json");
        adanav_sim::write_atomic(&path, json.as_bytes())
            .map_err(|e| err(format!("{}: {e}", path.display())))?;
    }
    Ok(serde_json::json!({
        "ran": summary.ran,
        "skipped": summary.skipped,
        "wall_s": summary.wall_s,
        "parse_failures": summary.parse_failures,
        "slot_occupancy": summary.slot_occupancy,
        "throughput": t,
        "metrics": metrics,
    })
    .to_string())
}

/// Writes the episodes of `src` whose ids are in `ids` (file order kept) to `dst`, with the
/// gt entries of those episodes to `dst_gt` when given. Errors name ids not in the file.
#[pyfunction]
#[pyo3(signature = (src, ids, dst, src_gt=None, dst_gt=None))]
fn write_episode_subset(
    src: PathBuf,
    ids: Vec<String>,
    dst: PathBuf,
    src_gt: Option<PathBuf>,
    dst_gt: Option<PathBuf>,
) -> PyResult<usize> {
    let rd = |p: &Path, e: adanav_sim::SimError| err(format!("{}: {e}", p.display()));
    let mut file = adanav_sim::read_episodes(&src).map_err(|e| rd(&src, e))?;
    let want: HashSet<&str> = ids.iter().map(String::as_str).collect();
    let have: HashSet<String> = file
        .episodes
        .iter()
        .map(|e| e.episode_id.0.clone())
        .collect();
    if let Some(missing) = ids.iter().find(|i| !have.contains(i.as_str())) {
        return Err(err(format!("{}: no episode {missing:?}", src.display())));
    }
    file.episodes
        .retain(|e| want.contains(e.episode_id.0.as_str()));
    adanav_sim::write_episodes(&dst, &file).map_err(|e| rd(&dst, e))?;
    if let (Some(sg), Some(dg)) = (src_gt, dst_gt) {
        let mut gt = adanav_sim::read_gt(&sg).map_err(|e| rd(&sg, e))?;
        gt.retain(|k, _| want.contains(k.as_str()));
        adanav_sim::write_gt(&dg, &gt).map_err(|e| rd(&dg, e))?;
    }
    Ok(file.episodes.len())
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(default_checkpoint, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate_embedded, m)?)?;
    m.add_function(wrap_pyfunction!(write_episode_subset, m)?)?;
    Ok(())
}
