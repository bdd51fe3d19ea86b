//! `adanav ablate`: the paper's ablations on top of the main study (which it runs or
//! resumes first), each added as a table to the same report:
//!
//! - Table 8: single-mode UAR variants (description / summary / error correction only)
//!   and the generic prompt, each trained and evaluated with its own mode set;
//! - Table 5b: tau0 percentile x mode spacing delta;
//! - Table 5c: bump width sigma;
//! - the prior's units: thresholds in calibrated spreads against the paper's nats;
//! - the data-scale study (the paper's 1K / 2K / 3K training episodes): arms trained on
//!   fractions of the training mix;
//! - Table 2: zero-shot cross-dataset: a UAR block trained on R2R-style instructions only,
//!   evaluated on RxR-style val_unseen (base and AdaNav);
//! - the SR-versus-calls frontier: fixed intervals, random, the prior and AdaNav at calls
//!   budgets against the interval of matched calls, with a plot
//!   ([`crate::study::frontier`]).
//!
//! Every row is paired against the base on the same episodes (McNemar, bootstrap).
//!
//! An arm whose settings equal the main run's reuses the main run. Every arm resumes.

use std::path::PathBuf;

use anyhow::Context;

use adanav::{ModeSetKind, PriorConfig, TrainConfig, TriggerKind};
use adanav_eval::ReasoningMode;
use adanav_report::{
    write_results_json, write_results_md, Comparison, Metric, PairedRow, Table, VariantResult,
};
use adanav_run::Reasoning;

use crate::study::main_table::{run_main, write_main_report, Evaluated};
use crate::study::{read_config, split_file, Study, StudyOverrides};

/// Arguments of `adanav ablate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Study config (TOML; the same as the demo's to extend its report).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Study / report directory (the demo's to extend its report).
    #[arg(long, default_value = "runs/demo")]
    pub out: PathBuf,
    /// Continue a study in --out (needed when the demo already ran there).
    #[arg(long)]
    pub resume: bool,
    /// val_unseen episodes evaluated (overrides the config).
    #[arg(long = "eval-episodes")]
    pub eval_episodes: Option<usize>,
    #[command(flatten)]
    pub overrides: StudyOverrides,
}

fn eval_arm(
    study: &mut Study,
    name: &str,
    description: &str,
    run: &std::path::Path,
    modes: ModeSetKind,
    style: &str,
    limit: usize,
) -> anyhow::Result<Evaluated> {
    let policy = study.policy(run, TriggerKind::AdaNav)?;
    let episodes = split_file(&study.cfg.data, style, "val_unseen");
    let records = study.variant(name, &episodes, limit, Reasoning::None, Some(policy), modes)?;
    let row = VariantResult::from_records(name, description, &records)
        .with_context(|| format!("summarising `{name}`"))?;
    Ok(Evaluated { row, records })
}

/// Each arm of a table against `against`, paired on the episodes both ran.
fn paired_against(arms: &[&Evaluated], against: &Evaluated, seed: u64) -> Vec<PairedRow> {
    arms.iter()
        .filter(|a| a.row.name != against.row.name)
        .filter_map(|a| {
            PairedRow::of(
                (&a.row.name, &a.records),
                (&against.row.name, &against.records),
                seed,
            )
        })
        .collect()
}

/// A copy of the main AdaNav row under another name (a sweep cell whose settings are the
/// main run's).
fn as_main(ada: &Evaluated, name: &str, description: String) -> Evaluated {
    Evaluated {
        row: VariantResult {
            name: name.to_string(),
            description,
            ..ada.row.clone()
        },
        records: ada.records.clone(),
    }
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut cfg = read_config(args.config.as_deref())?;
    if let Some(n) = args.eval_episodes {
        cfg.eval_episodes = n;
    }
    args.overrides.apply(&mut cfg);
    let mut study = Study::open(&args.out, cfg, args.resume)?;
    let main = run_main(&mut study)?;
    write_main_report(&mut study, &main)?;
    let n = study.cfg.eval_episodes;
    let seed = study.cfg.seed;
    let take = |name: &str| -> anyhow::Result<Evaluated> {
        let v = main
            .variants
            .iter()
            .find(|v| v.row.name == name)
            .with_context(|| format!("the main run has no {name} row"))?;
        Ok(Evaluated {
            row: v.row.clone(),
            records: v.records.clone(),
        })
    };
    let ada_main = take("AdaNav")?;
    let base_main = take("base")?;
    let main_cal_pct = study.cfg.calibration_percentile;
    let main_train = study.cfg.train.clone();
    let mut tables = Vec::new();
    let table = |id: &str, title: &str, caption: String, rows: Vec<Evaluated>| {
        let refs: Vec<&Evaluated> = rows.iter().collect();
        Table {
            id: id.into(),
            title: title.into(),
            caption,
            comparisons: Vec::new(),
            paired: paired_against(&refs, &base_main, seed),
            rows: rows.into_iter().map(|e| e.row).collect(),
        }
    };

    // Table 8: modes.
    if study.cfg.ablate.modes {
        let mut rows = Vec::new();
        let cal = study.calibrate(main_cal_pct)?;
        for (kind, label) in [
            (ModeSetKind::All, "all three modes"),
            (
                ModeSetKind::Single(ReasoningMode::Description),
                "description only",
            ),
            (ModeSetKind::Single(ReasoningMode::Summary), "summary only"),
            (
                ModeSetKind::Single(ReasoningMode::ErrorCorrection),
                "error correction only",
            ),
            (ModeSetKind::Generic, "generic prompt"),
        ] {
            let arm = format!("modes_{}", label.replace(' ', "_"));
            if kind == main_train.modes {
                rows.push(as_main(
                    &ada_main,
                    &arm,
                    format!("= the main AdaNav run ({label})"),
                ));
                continue;
            }
            let tcfg = TrainConfig {
                modes: kind.clone(),
                ..study.train_config(&cal)
            };
            let run = study.train_arm(&arm, &tcfg)?;
            rows.push(eval_arm(&mut study, &arm, label, &run, kind, "r2r", n)?);
        }
        tables.push(table(
            "modes",
            "Reasoning modes (Table 8)",
            format!(
                "A UAR block trained and evaluated with each mode set; {n} val_unseen episodes each, paired against the base."
            ),
            rows,
        ));
    }

    // Table 5b: tau0 percentile x delta.
    let units = match main_train.prior.units {
        adanav::PriorUnits::Nats => "nats",
        adanav::PriorUnits::Spread => "spreads",
    };
    let mut rows = Vec::new();
    for &p in &study.cfg.ablate.percentiles.clone() {
        let cal = study.calibrate(p)?;
        for &delta in &study.cfg.ablate.deltas.clone() {
            let name = format!("p{p}_delta{delta}");
            if p == main_cal_pct && delta == main_train.prior.delta {
                rows.push(as_main(
                    &ada_main,
                    &name,
                    format!("= the main AdaNav run (p{p}, delta {delta} {units})"),
                ));
                continue;
            }
            let mut tcfg = study.train_config(&cal);
            tcfg.prior.delta = delta;
            let run = study.train_arm(&name, &tcfg)?;
            let modes = tcfg.modes.clone();
            let desc = format!("tau0 = {:.3} (p{p}), delta = {delta} {units}", cal.tau0);
            rows.push(eval_arm(&mut study, &name, &desc, &run, modes, "r2r", n)?);
        }
    }
    tables.push(table(
        "tau_delta",
        "Prior: tau0 percentile x delta (Table 5b)",
        format!("AdaNav trained and evaluated per setting; {n} val_unseen episodes each, paired against the base."),
        rows,
    ));

    // Table 5c: sigma.
    let cal = study.calibrate(main_cal_pct)?;
    let mut rows = Vec::new();
    for &sigma in &study.cfg.ablate.sigmas.clone() {
        let name = format!("sigma{sigma}");
        if sigma == main_train.prior.sigma {
            rows.push(as_main(
                &ada_main,
                &name,
                format!("= the main AdaNav run (sigma {sigma} {units})"),
            ));
            continue;
        }
        let mut tcfg = study.train_config(&cal);
        tcfg.prior.sigma = sigma;
        let run = study.train_arm(&name, &tcfg)?;
        let modes = tcfg.modes.clone();
        let desc = format!("sigma = {sigma} {units}");
        rows.push(eval_arm(&mut study, &name, &desc, &run, modes, "r2r", n)?);
    }
    tables.push(table(
        "sigma",
        "Prior: bump width sigma (Table 5c)",
        format!("AdaNav trained and evaluated per sigma; {n} val_unseen episodes each, paired against the base."),
        rows,
    ));

    // The prior's units: thresholds in calibrated spreads vs the paper's nats.
    if study.cfg.ablate.prior_units {
        let (other, label, arm) = match main_train.prior.units {
            adanav::PriorUnits::Spread => (
                PriorConfig::default(),
                "paper's nats: delta 0.2, sigma 0.15",
                "prior_nats",
            ),
            adanav::PriorUnits::Nats => (
                PriorConfig::in_spreads(),
                "calibrated spreads: delta 1, sigma 0.75",
                "prior_spread",
            ),
        };
        let tcfg = TrainConfig {
            prior: cal.apply(other),
            ..study.train_config(&cal)
        };
        let run = study.train_arm(arm, &tcfg)?;
        let modes = tcfg.modes.clone();
        let mut rows = vec![as_main(
            &ada_main,
            "AdaNav",
            format!(
                "the main run (delta {} / sigma {} {units})",
                main_train.prior.delta, main_train.prior.sigma
            ),
        )];
        rows.push(eval_arm(&mut study, arm, label, &run, modes, "r2r", n)?);
        // w/o RL with the other units: what the prior alone proposes.
        let prior_only = study.policy(&run, TriggerKind::PriorOnly)?;
        let episodes = split_file(&study.cfg.data, "r2r", "val_unseen");
        let name = format!("{arm}_wo_RL");
        let records = study.variant(
            &name,
            &episodes,
            n,
            Reasoning::None,
            Some(prior_only),
            tcfg.modes.clone(),
        )?;
        let row = VariantResult::from_records(&name, &format!("prior only, {label}"), &records)?;
        rows.push(Evaluated { row, records });
        tables.push(table(
            "prior_units",
            "Prior thresholds: calibrated spreads vs the paper's nats",
            format!(
                "tau0 = {:.3}, spread = {:.4} nats (std of per-episode H_score maxima); {n} val_unseen episodes each, paired against the base.",
                cal.tau0, cal.spread
            ),
            rows,
        ));
    }

    // The data-scale study: smaller training sets, trained as long per episode.
    if !study.cfg.ablate.data_scales.is_empty() {
        let full = study.cfg.train_episodes;
        let share = study.cfg.train_rxr_share;
        let mut rows = Vec::new();
        for &f in &study.cfg.ablate.data_scales.clone() {
            if !(f > 0.0 && f < 1.0) {
                anyhow::bail!("ablate.data_scales: {f} is not in (0, 1)");
            }
            let episodes = ((full as f64 * f).round() as usize).max(1);
            let tcfg = TrainConfig {
                iterations: ((main_train.iterations as f64 * f).round() as usize).max(1),
                ..study.train_config(&cal)
            };
            let arm = format!("data_{episodes}");
            let run = study.train_arm_on(&arm, &tcfg, episodes, share)?;
            let modes = tcfg.modes.clone();
            let desc = format!(
                "{episodes} training episodes x G = {}, {} iterations",
                tcfg.group_size, tcfg.iterations
            );
            rows.push(eval_arm(&mut study, &arm, &desc, &run, modes, "r2r", n)?);
        }
        rows.push(as_main(
            &ada_main,
            &format!("data_{full}"),
            format!(
                "= the main AdaNav run ({full} training episodes x G = {}, {} iterations)",
                main_train.group_size, main_train.iterations
            ),
        ));
        tables.push(table(
            "data_scale",
            "Training data scale (the paper's 1K / 2K / 3K study)",
            format!("AdaNav trained on growing prefixes of the training mix; {n} val_unseen episodes each, paired against the base."),
            rows,
        ));
    }

    // Table 2: cross-dataset zero-shot. A main arm trained on a mix with RxR-style episodes
    // is not zero-shot: an R2R-style-only arm of the same size is trained for this row.
    let nx = match study.cfg.ablate.cross_dataset_episodes {
        0 => n,
        k => k,
    };
    let r2r_run = if study.cfg.train_rxr_share > 0.0 {
        let tcfg = study.train_config(&cal);
        let full = study.cfg.train_episodes;
        study.train_arm_on("r2r_only", &tcfg, full, 0.0)?
    } else {
        main.train_dir.clone()
    };
    let rxr = split_file(&study.cfg.data, "rxr", "val_unseen");
    let modes = study.cfg.train.modes.clone();
    let base_records = study.variant("rxr_base", &rxr, nx, Reasoning::None, None, modes.clone())?;
    let base_rxr = Evaluated {
        row: VariantResult::from_records(
            "base (RxR)",
            "no reasoning, RxR-style val_unseen",
            &base_records,
        )?,
        records: base_records,
    };
    let ada_rxr = eval_arm(
        &mut study,
        "rxr_AdaNav",
        "UAR block trained on R2R-style episodes only, zero-shot on RxR-style val_unseen",
        &r2r_run,
        modes.clone(),
        "rxr",
        nx,
    )?;
    let mut paired = paired_against(&[&ada_rxr], &base_rxr, seed);
    let comparisons = vec![Comparison::delta(
        "AdaNav SR vs base on RxR (zero-shot)",
        Metric::Sr,
        &ada_rxr.row,
        &base_rxr.row,
        None,
        None,
    )];
    let mut rows = vec![
        base_main.row.clone(),
        ada_main.row.clone(),
        base_rxr.row.clone(),
        ada_rxr.row.clone(),
    ];
    if study.cfg.train_rxr_share > 0.0 {
        let mixed = eval_arm(
            &mut study,
            "rxr_AdaNav_mixed",
            "the main UAR block (trained on the R2R + RxR mix), on RxR-style val_unseen",
            &main.train_dir,
            modes,
            "rxr",
            nx,
        )?;
        paired.extend(paired_against(&[&mixed], &base_rxr, seed));
        rows.push(mixed.row);
    }
    tables.push(Table {
        id: "cross_dataset".into(),
        title: "Cross-dataset: trained on R2R-style, evaluated on RxR-style (Table 2)".into(),
        caption: format!(
            "{nx} RxR-style val_unseen episodes; the R2R rows are the main table's ({n} episodes)."
        ),
        comparisons,
        paired,
        rows,
    });

    // The SR-versus-calls frontier.
    let mut plots = Vec::new();
    if study.cfg.ablate.frontier.enabled() {
        let (t, p) = crate::study::frontier::run_frontier(&mut study, &main)?;
        tables.push(t);
        plots.push(p);
    }

    let mut report = adanav_report::read_results_json(&study.dir)
        .context("reading the report written by the main study")?;
    for t in tables {
        report.upsert_table(t);
    }
    for p in plots {
        report.upsert_plot(p);
    }
    if let Some(obj) = report.config.as_object_mut() {
        obj.insert("stage_wall_s".into(), serde_json::to_value(&study.timings)?);
    }
    write_results_json(&study.dir, &report)?;
    write_results_md(&study.dir, &report)?;
    println!(
        "report: {} ({:.0} s in this call)",
        study.dir.join("results.md").display(),
        study.elapsed()
    );
    Ok(())
}
