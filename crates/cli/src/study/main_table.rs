//! The main table of the study (the paper's Table 5): stages 1-4 (dataset, calibration,
//! the two training arms or the committed UAR blocks, the seven variants on val_unseen)
//! and stage 5 (results.md / results.json, plots, the episode GIF). `adanav demo` runs it
//! alone; `adanav ablate` runs it first and adds its tables to the same report.

use std::path::{Path, PathBuf};

use anyhow::Context;

use adanav::{CalibrationStatistic, PriorConfig, TrainConfig, TriggerKind};
use adanav_eval::EpisodeRecord;
use adanav_report::{
    entropy_by_step, episode_gif, hard_trigger_share, mode_by_step, plot_curve,
    plot_entropy_by_step, plot_hard_share, plot_mode_by_step, plot_reasoning_histogram,
    random_matched_rate, reasoning_steps_histogram, write_results_json, write_results_md,
    Comparison, CurvePoint, GifEpisode, GifOptions, Metric, PairedRow, PlotRef, StudyReport, Table,
    VariantResult,
};
use adanav_run::Reasoning;

use super::{split_file, Study};

/// Step bin of the by-step analytics, decision steps.
pub const STEP_BIN: usize = 5;

/// One evaluated variant.
pub struct Evaluated {
    /// Row of the table.
    pub row: VariantResult,
    /// Its scored records.
    pub records: Vec<EpisodeRecord>,
}

/// The main study's variants, in report order.
pub struct MainRun {
    /// base, always, interval, random, w/o RL, w/o HP, AdaNav.
    pub variants: Vec<Evaluated>,
    /// The prior of the main arm (its calibrated tau0 and spread; the committed blocks' own
    /// when the study evaluates them).
    pub prior: PriorConfig,
    /// Calibrated tau0 of the main arm.
    pub tau0: f64,
    /// How the UAR blocks were obtained (for the caption).
    pub training: String,
    /// Where tau0 came from when the blocks are the committed ones.
    pub committed_calibration: Option<String>,
    /// The main training run directory.
    pub train_dir: PathBuf,
}

/// Runs (or reuses) variant `name` on the study's val_unseen episodes and summarises it.
pub fn evaluated(
    study: &mut Study,
    name: &str,
    description: &str,
    reasoning: Reasoning,
    policy: Option<adanav_run::LearnedPolicy>,
) -> anyhow::Result<Evaluated> {
    let episodes = split_file(&study.cfg.data, "r2r", "val_unseen");
    let n = study.cfg.eval_episodes;
    let modes = study.cfg.train.modes.clone();
    let records = study.variant(name, &episodes, n, reasoning, policy, modes)?;
    let row = VariantResult::from_records(name, description, &records)
        .with_context(|| format!("summarising `{name}`"))?;
    Ok(Evaluated { row, records })
}

/// Stages 1-4 of the main study.
pub fn run_main(study: &mut Study) -> anyhow::Result<MainRun> {
    study.ensure_dataset()?;
    let cal = study.calibrate(study.cfg.calibration_percentile)?;
    let tcfg = study.train_config(&cal);
    let train_dir = study.trained_arm("main", &tcfg)?;
    let interval = study.cfg.interval;
    // With one mode enabled there is no choice of mode to describe.
    let several = adanav::mode::ModeSet::from_kind(&study.cfg.train.modes)
        .map(|m| m.modes().len() > 1)
        .unwrap_or(true);
    let always = if several {
        "reasoning at every decision step (mode uniform over the enabled ones)"
    } else {
        "reasoning at every decision step"
    };
    let mut v = vec![
        evaluated(study, "base", "no reasoning", Reasoning::None, None)?,
        evaluated(study, "always", always, Reasoning::Always, None)?,
        evaluated(
            study,
            &format!("interval-{interval}"),
            &format!("reasoning every {interval} decision steps"),
            Reasoning::Every(interval),
            None,
        )?,
    ];
    let prior = study.policy(&train_dir, TriggerKind::PriorOnly)?;
    v.push(evaluated(
        study,
        "w/o RL",
        "entropy prior only (lambda = 1)",
        Reasoning::None,
        Some(prior),
    )?);
    // "w/o HP" is its own training arm: RL without the heuristic prior (lambda = 0 while
    // training, as the paper's ablation). Evaluating the main arm at lambda = 0 instead would
    // repeat AdaNav whenever the schedule anneals to 0.
    let rl_cfg = TrainConfig {
        trigger: TriggerKind::LearnedOnly,
        ..tcfg.clone()
    };
    let rl_dir = study.trained_arm("rl_only", &rl_cfg)?;
    let learned = study.policy(&rl_dir, TriggerKind::LearnedOnly)?;
    v.push(evaluated(
        study,
        "w/o HP",
        "UAR block trained and used without the prior (lambda = 0 throughout)",
        Reasoning::None,
        Some(learned),
    )?);
    let ada = study.policy(&train_dir, TriggerKind::AdaNav)?;
    let ada_eval = evaluated(
        study,
        "AdaNav",
        "prior fused with the UAR block at the final lambda",
        Reasoning::None,
        Some(ada),
    )?;
    let rate = random_matched_rate(&ada_eval.records);
    let random = evaluated(
        study,
        "random",
        &format!("reasoning with probability {rate:.4} per decision (AdaNav's rate)"),
        Reasoning::Random(rate),
        None,
    )?;
    // Report order: base, always, interval, random, w/o RL, w/o HP, AdaNav.
    v.insert(3, random);
    v.push(ada_eval);
    let meta = adanav::checkpoint::load_meta(&train_dir)?
        .with_context(|| format!("{} holds no checkpoint", train_dir.display()))?;
    let training = match &study.cfg.uar {
        Some(dir) => format!(
            "UAR blocks: the committed `{}` ({} iterations x {} episodes x G = {} rollouts; \
             its provenance.json gives the command, config, seed and time)",
            dir.display(),
            meta.iterations_done,
            meta.config.episodes_per_iteration,
            meta.config.group_size
        ),
        None => format!(
            "UAR trained {} iterations x {} episodes x G = {} rollouts on the first {} train \
             episodes ({:.0} % RxR-style)",
            meta.config.iterations,
            meta.config.episodes_per_iteration,
            meta.config.group_size,
            study.cfg.train_episodes,
            100.0 * study.cfg.train_rxr_share
        ),
    };
    let committed_calibration = match &study.cfg.uar {
        Some(dir) => {
            let path = crate::default_model::resolve_uar(dir)?.join(crate::study::PROVENANCE_FILE);
            let prov: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(&path)
                    .with_context(|| format!("reading {}", path.display()))?,
            )
            .with_context(|| format!("parsing {}", path.display()))?;
            let n = prov["study_config"]["calibration_episodes"]
                .as_u64()
                .unwrap_or(0);
            Some(format!(
                "the committed blocks' calibration on {n} val_seen episodes, {}",
                path.display()
            ))
        }
        None => None,
    };
    Ok(MainRun {
        committed_calibration,
        variants: v,
        prior: meta.config.prior,
        tau0: meta.config.prior.tau0,
        training,
        train_dir,
    })
}

/// Every variant against the base, and AdaNav against the fixed interval, episode by
/// episode (the paper reports none of these; at 1,000 episodes one SR point is noise).
fn paired_rows(main: &MainRun, base: &str, interval: &str, seed: u64) -> Vec<PairedRow> {
    let find = |name: &str| main.variants.iter().find(|e| e.row.name == name);
    let mut out = Vec::new();
    let mut push = |v: &Evaluated, against: &str| {
        if let Some(a) = find(against) {
            if let Some(p) =
                PairedRow::of((&v.row.name, &v.records), (&a.row.name, &a.records), seed)
            {
                out.push(p);
            }
        }
    };
    for v in main.variants.iter().filter(|v| v.row.name != base) {
        push(v, base);
    }
    if let Some(ada) = find("AdaNav") {
        push(ada, interval);
    }
    out
}

fn row<'a>(main: &'a MainRun, name: &str) -> anyhow::Result<&'a Evaluated> {
    main.variants
        .iter()
        .find(|e| e.row.name == name)
        .with_context(|| format!("variant `{name}` missing"))
}

fn absolute(
    what: &str,
    value: f64,
    unit: &str,
    paper: Option<f64>,
    target: (&str, bool),
) -> Comparison {
    Comparison::absolute(
        what,
        value,
        unit,
        paper,
        Some(target.0.to_string()),
        Some(target.1),
    )
}

/// Stage 5: results.md / results.json, plots and the GIF.
pub fn write_main_report(study: &mut Study, main: &MainRun) -> anyhow::Result<()> {
    let dir = study.dir.clone();
    let base = row(main, "base")?;
    let ada = row(main, "AdaNav")?;
    let interval = row(main, &format!("interval-{}", study.cfg.interval))?;
    let hard = hard_trigger_share(&ada.records, &base.records, STEP_BIN)?;
    let calls = ada.row.reasoning_calls_per_episode;
    let mut comparisons = vec![
        Comparison::delta(
            "AdaNav SR vs base",
            Metric::Sr,
            &ada.row,
            &base.row,
            Some(10.7),
            Some(10.0),
        ),
        Comparison::delta(
            "AdaNav SR vs fixed interval",
            Metric::Sr,
            &ada.row,
            &interval.row,
            Some(7.6),
            Some(5.0),
        ),
        absolute(
            "AdaNav reasoning calls per episode",
            calls,
            "calls",
            Some(2.5),
            ("<= 3", calls <= 3.0),
        ),
    ];
    if hard.overall.is_some() {
        // The chance level (share of decision steps that lie in base-failed episodes) is
        // what a trigger blind to difficulty would get; say it beside the share.
        let what = format!(
            "share of AdaNav's triggers in base-failed episodes from decision step {} on (chance level {})",
            hard.first_step,
            fmt_pct(hard.chance)
        );
        comparisons.push(Comparison::share(
            &what,
            hard.in_hard,
            hard.triggers,
            Some(71.0),
            hard.chance.map(|c| 100.0 * c),
        ));
    }
    let always = row(main, "always")?;
    comparisons.push(Comparison::delta(
        "always-reason SR vs base (does reasoning carry information?)",
        Metric::Sr,
        &always.row,
        &base.row,
        None,
        Some(10.0),
    ));
    let n = base.records.len();
    let table = Table {
        id: "main".into(),
        title: "Main comparison on val_unseen (Table 5): base, always, fixed interval, random, w/o RL, w/o HP, AdaNav".into(),
        caption: format!(
            "{n} val_unseen episodes per variant (R2R-style), embedded base model `{}`; tau0 = {:.4} nats \
             ({}; the prior's argmax reasons where H_score exceeds {:.4}); {}.",
            study.cfg.checkpoint.display(),
            main.tau0,
            match &main.committed_calibration {
                Some(note) => note.clone(),
                None => format!(
                    "percentile {} of per-episode maxima of {} over {} val_seen episodes without reasoning",
                    study.cfg.calibration_percentile,
                    match study.cfg.calibration_statistic {
                        CalibrationStatistic::HScore => "H_score (running mean entropy)",
                        CalibrationStatistic::StepEntropy => "step entropy",
                    },
                    study.cfg.calibration_episodes
                ),
            },
            main.prior.reasoning_threshold(),
            main.training,
        ),
        rows: main.variants.iter().map(|e| e.row.clone()).collect(),
        comparisons,
        paired: paired_rows(main, &base.row.name, &interval.row.name, study.cfg.seed),
    };
    // Plots: Fig. 3 from the base model, Fig. 4 and Table 4 from AdaNav.
    let plots_dir = dir.join(adanav_report::PLOTS_DIR);
    std::fs::create_dir_all(&plots_dir)?;
    let mut plots = Vec::new();
    let curves = entropy_by_step(&base.records)?;
    let f = format!("{}/entropy_by_step.png", adanav_report::PLOTS_DIR);
    plot_entropy_by_step(&dir.join(&f), &curves)?;
    plots.push(PlotRef {
        file: f,
        title: "Base model: action entropy per step, successful vs failed (Fig. 3)".into(),
        caption: format!(
            "Mean action entropy over {} successful and {} failed base episodes (mean {} vs {} nats), with 95 % bands (mean ± 1.96 standard errors of the episodes' entropies at each step; steps with at least 5 episodes).",
            curves.n_success,
            curves.n_failure,
            fmt_opt(curves.mean_success),
            fmt_opt(curves.mean_failure)
        ),
    });
    let hist = reasoning_steps_histogram(&ada.records);
    let f = format!("{}/reasoning_histogram.png", adanav_report::PLOTS_DIR);
    plot_reasoning_histogram(&dir.join(&f), &hist)?;
    plots.push(PlotRef {
        file: f,
        title: "AdaNav: reasoning calls per trajectory (Fig. 4a)".into(),
        caption: format!("Over {} val_unseen episodes.", ada.records.len()),
    });
    let bins = mode_by_step(&ada.records, STEP_BIN)?;
    let f = format!("{}/mode_by_step.png", adanav_report::PLOTS_DIR);
    plot_mode_by_step(&dir.join(&f), &bins)?;
    plots.push(PlotRef {
        file: f,
        title: "AdaNav: reasoning invocations per step by mode (Fig. 4b)".into(),
        caption: format!("Bins of {STEP_BIN} steps."),
    });
    let f = format!("{}/hard_share.png", adanav_report::PLOTS_DIR);
    plot_hard_share(&dir.join(&f), &hard)?;
    plots.push(PlotRef {
        file: f,
        title: "AdaNav: share of triggers in base-failed episodes by step (Table 4)".into(),
        caption: format!(
            "{} of {} triggers from decision step {} on fall in the {} of {} episodes the base model fails (chance: {}); as in the paper, the {} triggers at step 0 are left out. Error bars: Wilson 95 % per step bin.",
            hard.in_hard,
            hard.triggers,
            hard.first_step,
            hard.hard_episodes,
            hard.episodes,
            fmt_pct(hard.chance),
            hard.excluded_triggers
        ),
    });
    for arm in super::HELDOUT_ARMS {
        let run = dir.join("train").join(arm);
        let points = super::read_heldout(&run.join(super::HELDOUT_FILE))?;
        if points.is_empty() {
            continue;
        }
        let f = format!("{}/heldout_{arm}.png", adanav_report::PLOTS_DIR);
        let curve: Vec<CurvePoint> = points
            .iter()
            .map(|p| CurvePoint {
                x: p.iteration as f64,
                y: 100.0 * p.sr,
                lo: 100.0 * p.sr_lo,
                hi: 100.0 * p.sr_hi,
            })
            .collect();
        let listing = points
            .iter()
            .map(|p| {
                format!(
                    "{}: {:.1} % [{:.1}, {:.1}], {:.2} calls/ep, lambda {:.2}",
                    p.iteration,
                    100.0 * p.sr,
                    100.0 * p.sr_lo,
                    100.0 * p.sr_hi,
                    p.calls_per_episode,
                    p.lambda
                )
            })
            .collect::<Vec<_>>()
            .join("; ");
        let n = points[0].episodes;
        plot_curve(
            &dir.join(&f),
            &format!("Held-out SR during training, arm {arm}"),
            "training iteration",
            "SR on val_seen (%)",
            &curve,
            &format!("{n} val_seen episodes per point; band: Wilson 95 %"),
        )?;
        plots.push(PlotRef {
            file: f,
            title: format!("Held-out learning curve of the `{arm}` arm"),
            caption: format!(
                "The block after each iteration shown, evaluated with the trigger the arm trains with (AdaNav at that iteration's lambda for `main`, the learned policy alone for `rl_only`) on the first {n} val_seen episodes (never val_unseen). Iteration: SR [Wilson 95 %], reasoning calls per episode, lambda — {listing}."
            ),
        });
    }
    if let Some(p) = write_gif(
        &dir,
        &ada.records,
        study.cfg.gif_max_frames,
        &study.cfg.data,
    )? {
        plots.push(p);
    }
    let title = match study.cfg.reasoning_text {
        t if t.is_oracle() => format!(
            "AdaNav study (embedded model, procedural houses) — reasoning with the oracle's \
             texts (`{t}`): privileged ground truth, a reasoner of known value, not a result of \
             the model"
        ),
        _ => "AdaNav study (embedded model, procedural houses)".to_string(),
    };
    let mut report = adanav_report::read_results_json(&dir).unwrap_or(StudyReport {
        title: title.clone(),
        seed: study.cfg.seed,
        config: serde_json::Value::Null,
        dataset: study.cfg.data.display().to_string(),
        split: "val_unseen".into(),
        tables: Vec::new(),
        plots: Vec::new(),
    });
    report.title = title;
    report.config = serde_json::json!({
        "study": study.cfg,
        "tau0": main.tau0,
        "model": study.model.net().config,
        "train_run": main.train_dir,
        "stage_wall_s": study.timings,
    });
    report.upsert_table(table);
    for p in plots {
        report.upsert_plot(p);
    }
    write_results_json(&dir, &report)?;
    write_results_md(&dir, &report)?;
    Ok(())
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or("n/a".into(), |v| format!("{v:.3}"))
}

fn fmt_pct(v: Option<f64>) -> String {
    v.map_or("n/a".into(), |v| format!("{:.1}%", v * 100.0))
}

/// The GIF of one AdaNav episode: the first that reasoned and succeeded, else the first
/// that reasoned, else the first.
fn write_gif(
    dir: &Path,
    records: &[EpisodeRecord],
    max_frames: usize,
    data: &Path,
) -> anyhow::Result<Option<PlotRef>> {
    let reasoned = |r: &&EpisodeRecord| r.total_reasoning_calls() > 0;
    let ok = |r: &&EpisodeRecord| r.metrics.is_some_and(|m| m.success > 0.5);
    let pick = records
        .iter()
        .find(|r| reasoned(r) && ok(r))
        .or_else(|| records.iter().find(reasoned))
        .or_else(|| records.first());
    let Some(rec) = pick else {
        return Ok(None);
    };
    let episodes = split_file(data, "r2r", "val_unseen");
    let file = adanav_sim::read_episodes(&episodes)
        .with_context(|| format!("reading {}", episodes.display()))?;
    let Some(ep) = file
        .episodes
        .iter()
        .find(|e| e.episode_id.0 == rec.episode_id)
    else {
        return Ok(None);
    };
    let house = adanav_sim::scene::house_for_episode_scene(
        &ep.scene_id,
        &ep.episode_id.0,
        &adanav_sim::housegen::HouseConfig::default(),
    )?;
    let gif = GifEpisode {
        reference_path: &ep.reference_path,
        goal: ep
            .goals
            .first()
            .map(|g| (g.position, g.radius.unwrap_or(3.0))),
        instruction: Some(&ep.instruction.instruction_text),
    };
    let opts = GifOptions {
        max_frames,
        ..GifOptions::default()
    };
    let name = "episode.gif";
    episode_gif(&dir.join(name), &house, &gif, rec, &opts)?;
    Ok(Some(PlotRef {
        file: name.into(),
        title: format!("AdaNav on val_unseen episode {}", rec.episode_id),
        caption: format!(
            "Egocentric frames beside the top-down map; reasoning text shown when it fires ({} calls, {}).",
            rec.total_reasoning_calls(),
            if rec.metrics.is_some_and(|m| m.success > 0.5) {
                "success"
            } else {
                "failure"
            }
        ),
    }))
}
