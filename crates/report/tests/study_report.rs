//! End to end: records of two variants -> results table, figure set, results.json and
//! results.md; then a second table merged into the report read back from disk.

use std::collections::BTreeMap;

use adanav_eval::{EpisodeMetrics, EpisodeRecord, ReasoningMode, StepRecord};
use adanav_report::*;

/// `n` episodes; the base fails every third; the variant reasons at every other step.
fn records(n: usize, reasoning: bool) -> Vec<EpisodeRecord> {
    (0..n)
        .map(|e| {
            let ok = if reasoning { e % 5 != 0 } else { e % 3 != 0 };
            let steps: Vec<StepRecord> = (0..6 + e % 4)
                .map(|i| StepRecord {
                    entropy: Some(if ok { 1.0 / (1 + i) as f64 } else { 1.3 }),
                    mode: (reasoning && i % 2 == 0).then_some(ReasoningMode::ALL[i % 3]),
                    ..Default::default()
                })
                .collect();
            let mut calls = BTreeMap::new();
            for m in steps.iter().filter_map(|s| s.mode) {
                *calls.entry(m).or_insert(0) += 1;
            }
            EpisodeRecord {
                episode_id: format!("ep{e}"),
                steps,
                reasoning_tokens: calls.values().sum::<u32>() as u64 * 25,
                reasoning_calls: calls,
                metrics: Some(EpisodeMetrics {
                    distance_to_goal: if ok { 1.0 } else { 5.0 },
                    success: ok as u8 as f64,
                    oracle_success: 1.0,
                    spl: 0.8 * ok as u8 as f64,
                    ndtw: 0.5,
                    ..Default::default()
                }),
                wall_ms: 50.0,
                ..Default::default()
            }
        })
        .collect()
}

#[test]
fn study_report_is_written_read_back_and_merged() {
    let dir = tempfile::tempdir().unwrap();
    let (ada, base) = (records(15, true), records(15, false));
    let a = VariantResult::from_records("AdaNav", "learned trigger", &ada).unwrap();
    let b = VariantResult::from_records("base", "no reasoning", &base).unwrap();
    let cmp = Comparison::delta(
        "AdaNav SR vs base",
        Metric::Sr,
        &a,
        &b,
        Some(10.7),
        Some(10.0),
    );
    let mut report = StudyReport {
        title: "AdaNav study".into(),
        seed: 1,
        config: serde_json::json!({"agent": {"tau0": 0.5}}),
        dataset: "gen".into(),
        split: "val_unseen".into(),
        tables: vec![Table {
            id: "main".into(),
            title: "Main results (Table 5 layout)".into(),
            caption: "AdaNav against the base model.".into(),
            rows: vec![b, a],
            comparisons: vec![cmp],
            paired: Vec::new(),
        }],
        plots: vec![],
    };
    for p in write_study_plots(dir.path(), "", "AdaNav", &ada, Some(&base), 2).unwrap() {
        let img = image::open(dir.path().join(&p.file)).unwrap();
        assert_eq!((img.width(), img.height()), plots::PLOT_SIZE);
        report.upsert_plot(p);
    }
    assert_eq!(report.plots.len(), 4);
    write_results_json(dir.path(), &report).unwrap();
    write_results_md(dir.path(), &report).unwrap();

    // `adanav ablate`: read back, add a table, rewrite.
    let mut back = read_results_json(dir.path()).unwrap();
    assert_eq!(back, report);
    let mut modes = back.tables[0].clone();
    modes.id = "modes".into();
    modes.title = "Reasoning modes".into();
    back.upsert_table(modes);
    write_results_md(dir.path(), &back).unwrap();
    let md = std::fs::read_to_string(dir.path().join(RESULTS_MD)).unwrap();
    assert!(md.contains("## Main results (Table 5 layout)"));
    assert!(md.contains("## Reasoning modes"));
    assert!(md.contains(
        "![AdaNav: action entropy by decision step (Fig. 3)](plots/entropy_by_step.png)"
    ));
    assert!(md.contains("15 episodes per variant."));
    // SR: 12/15 vs 10/15 -> +13.3 points; no paired row: the point estimate decides.
    assert!(
        md.contains(
            "- AdaNav SR vs base: +13.3 points (paper: +10.7; target >= +10.0: met (point \
             estimate, no interval))"
        ),
        "{md}"
    );
    // SPL cells carry the bootstrap interval; the Table 4 caption says step 0 is left out.
    let spl = back.tables[0].rows[1].spl_interval.unwrap();
    assert!(spl.lo < spl.estimate && spl.estimate < spl.hi);
    assert!(md.contains(&format!(
        "| {:.1} [{:.1}, {:.1}] |",
        100.0 * spl.estimate,
        100.0 * spl.lo,
        100.0 * spl.hi
    )));
    assert!(md.contains("the 15 triggers at step 0"), "{md}");

    // With the paired row of AdaNav against base, the same claim shows the paired
    // interval: 15 episodes cannot tell +13.3 from +10 points.
    let paired = PairedRow::of(("AdaNav", &ada), ("base", &base), 1).unwrap();
    let mut main = back.tables[0].clone();
    main.paired = vec![paired];
    back.upsert_table(main);
    let c = &back.tables[0].comparisons[0];
    let i = c.interval.as_ref().unwrap().interval;
    assert!(i.lo < 10.0 && 10.0 < i.hi, "{i:?}");
    assert_eq!(c.met, None);
    let md = render_md(&back);
    assert!(
        md.contains(
            "over 15 episodes; paper: +10.7; target >= +10.0: not distinguishable from the target)"
        ),
        "{md}"
    );
    assert!(!md.contains("NaN") && !md.contains("n/a"), "{md}");
}

/// The replacements suggested for the CLI's own Comparison literal and its Table 4 line,
/// written as the CLI calls them (borrowed strings, the HardShare fields).
#[test]
fn comparison_constructors_take_what_the_cli_has() {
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
    let c = absolute("calls", 2.0, "calls", Some(2.5), ("<= 3", true));
    assert_eq!(
        c.render(),
        "calls: 2.0 calls (paper: 2.5; target <= 3: met (point estimate, no interval))"
    );
    let (ada, base) = (records(30, true), records(30, false));
    let hard = hard_trigger_share(&ada, &base, 2).unwrap();
    let what = format!(
        "share of AdaNav's triggers in base-failed episodes from decision step {} on",
        hard.first_step
    );
    let c = Comparison::share(
        &what,
        hard.in_hard,
        hard.triggers,
        Some(71.0),
        hard.chance.map(|c| 100.0 * c),
    );
    let i = c.interval.as_ref().unwrap().interval;
    assert!(i.lo <= c.value && c.value <= i.hi);
    assert!(c.render().starts_with(&what), "{}", c.render());
}
