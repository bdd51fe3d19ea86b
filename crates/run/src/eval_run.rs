//! The evaluation run behind `adanav eval`: the core agent loop over an episodes file with
//! continuous batching (`--batch` slots; a slot whose episode ends starts the next episode
//! at once), a heuristic reasoning trigger (none / always / every N decision steps), one
//! [`EpisodeRecord`] per finished episode appended to `DIR/records.jsonl` (one line written
//! and synced per episode, the moment it ends), `--resume` skipping the ids already there,
//! then scoring with adanav-eval (geodesic distance on the generated scenes) into
//! `DIR/metrics.json`, and throughput counters into `DIR/throughput.json`.
//!
//! A crash or a server that stays down loses only the episodes still running (each record
//! is written when its episode ends, through `Agent::run_stream`); rerunning with
//! `--resume` continues.

use std::collections::HashSet;
use std::time::Instant;

use adanav::{EnvSource, NavEnv, NavModel};
use adanav_eval::{EpisodeRecord, ScoreConfig, ScoreReport};
use adanav_model::sim_env::{RgbFrame, SimEnvConfig, SimEnvSource};
use adanav_sim::EpisodeFile;

use crate::error::{file_err, EvalRunError};
use crate::identity::check_run_identity;
use crate::options::EvalOptions;
use crate::progress::EvalProgress;
use crate::records::{append_record, default_gt_path, read_records, record_trajectories};

/// What a run produced.
#[derive(Debug)]
pub struct EvalSummary {
    /// Episodes run now.
    pub ran: usize,
    /// Episodes skipped because records.jsonl had them.
    pub skipped: usize,
    /// Wall time of this run's episodes, seconds.
    pub wall_s: f64,
    /// The score over every selected episode in records.jsonl (`None` without a gt file).
    pub report: Option<ScoreReport>,
    /// Parse failures over the records.
    pub parse_failures: u64,
    /// Mean share of the `batch` slots that held a running episode per env step of this
    /// run ([`adanav::StreamStats::occupancy`]; 0 when nothing ran).
    pub slot_occupancy: f64,
}

/// Runs the evaluation with `model` on the simulator ([`SimEnvSource`]); `progress` gets
/// an [`EvalProgress::Episodes`] every `batch` finished episodes.
pub fn run_eval<M: NavModel<Obs = RgbFrame>>(
    model: &mut M,
    opts: &EvalOptions,
    progress: impl FnMut(&EvalProgress),
) -> Result<EvalSummary, EvalRunError> {
    run_eval_in(model, opts, progress, SimEnvSource::new)
}

/// [`run_eval`] on envs of another observation type: `make_source` builds them over the
/// episodes still to run (the oracle-reasoning diagnostic's privileged envs,
/// [`crate::oracle_reasoning::OracleEnvSource`]).
pub fn run_eval_in<M, S>(
    model: &mut M,
    opts: &EvalOptions,
    mut progress: impl FnMut(&EvalProgress),
    make_source: impl FnOnce(Vec<adanav_sim::Episode>, SimEnvConfig) -> adanav::Result<S>,
) -> Result<EvalSummary, EvalRunError>
where
    M: NavModel,
    S: EnvSource,
    S::Env: NavEnv<Obs = M::Obs>,
{
    if opts.batch == 0 {
        return Err(adanav::CoreError::config("batch", "must be at least 1").into());
    }
    let file =
        adanav_sim::read_episodes(&opts.episodes).map_err(|e| file_err(&opts.episodes, e))?;
    let mut selected = file.episodes.clone();
    if let Some(n) = opts.limit {
        selected.truncate(n);
    }
    std::fs::create_dir_all(&opts.out).map_err(|e| file_err(&opts.out, e))?;
    let records_path = opts.out.join("records.jsonl");
    let existing = read_records(&records_path)?;
    if !opts.resume && !existing.is_empty() {
        return Err(file_err(
            &records_path,
            format!("already holds {} records; pass --resume to continue that run, or choose another --out", existing.len()),
        ));
    }
    check_run_identity(&opts.out, opts, !existing.is_empty(), &mut progress)?;
    let done: HashSet<String> = existing.iter().map(|r| r.episode_id.clone()).collect();
    let todo: Vec<_> = selected
        .iter()
        .filter(|e| !done.contains(&e.episode_id.0))
        .cloned()
        .collect();
    let skipped = selected.len() - todo.len();
    let source = make_source(todo, opts.agent.sim)?;
    let agent = opts.agent.build(model.feature_dims())?;
    let t0 = Instant::now();
    let mut ran = 0;
    // Continuous batching: a slot whose episode ends starts the next one at once. Each
    // episode's record is appended (and synced) the moment it ends, so a crash or a server
    // that stays down loses only the episodes still running.
    let mut write_err = None;
    let envs = (0..source.len()).map(|i| source.make(i).map(|e| (e, 0u64)));
    let streamed = agent.run_stream(model, envs, opts.batch, |_, r| {
        append_record(&records_path, &r.record).map_err(|e| {
            let msg = e.to_string();
            write_err = Some(e);
            // Stops the loop; the caller gets `write_err` itself.
            adanav::CoreError::Env {
                episode_id: r.record.episode_id.clone(),
                problem: msg,
            }
        })?;
        ran += 1;
        if ran % opts.batch == 0 || ran == source.len() {
            progress(&EvalProgress::Episodes {
                done: ran + skipped,
                total: selected.len(),
                skipped,
                wall_s: t0.elapsed().as_secs_f64(),
            });
        }
        Ok(())
    });
    if let Some(e) = write_err {
        return Err(e);
    }
    let stream = streamed?;
    let wall_s = t0.elapsed().as_secs_f64();

    let all = read_records(&records_path)?;
    let wanted: HashSet<&str> = selected.iter().map(|e| e.episode_id.0.as_str()).collect();
    let records: Vec<EpisodeRecord> = all
        .into_iter()
        .filter(|r| wanted.contains(r.episode_id.as_str()))
        .collect();
    let parse_failures = records.iter().map(|r| r.parse_failures as u64).sum();
    let gt_path = opts
        .gt
        .clone()
        .unwrap_or_else(|| default_gt_path(&opts.episodes));
    let report = if gt_path.exists() {
        let gt = adanav_sim::read_gt(&gt_path).map_err(|e| file_err(&gt_path, e))?;
        let sub = EpisodeFile {
            episodes: selected,
            ..file
        };
        let report = adanav_eval::score(
            &sub,
            &gt,
            &record_trajectories(&records),
            &ScoreConfig::default(),
        )?;
        let json = report.metrics_json()?;
        let path = opts.out.join("metrics.json");
        adanav_sim::write_atomic(&path, json.as_bytes()).map_err(|e| file_err(&path, e))?;
        Some(report)
    } else if opts.gt.is_some() {
        return Err(file_err(&gt_path, "gt file not found"));
    } else {
        progress(&EvalProgress::Note(format!(
            "no gt file at {} (pass --gt): records written, not scored",
            gt_path.display()
        )));
        None
    };
    Ok(EvalSummary {
        ran,
        skipped,
        wall_s,
        report,
        parse_failures,
        slot_occupancy: stream.occupancy(),
    })
}
