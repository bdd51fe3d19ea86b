//! The SR-versus-calls frontier of `adanav ablate`: where a trigger that reasons at the
//! right moments must show itself. A fixed interval is a strong baseline when a summary
//! stays in context, so a trained trigger is compared with the interval that spends about
//! as many calls, not only with the base.
//!
//! Rows, all on the same val_unseen episodes: the base, interval-N for each configured N,
//! always, the prior alone (the main table's w/o RL), AdaNav at its argmax (the main
//! table's row) and at each calls budget b (the threshold on p_final's reasoning mass that
//! gives b calls per episode on val_seen, `adanav_run::budget`), and a random trigger at
//! each budget row's measured rate. Paired rows: every trigger against the base; every
//! trigger that reasons against the interval nearest to it in calls per episode (by
//! ratio); each budget row against its random twin. The plot draws the families on a log
//! axis of calls with 95 % Wilson intervals.

use anyhow::{bail, Context};

use adanav::TriggerKind;
use adanav_eval::stats::wilson;
use adanav_report::{
    hard_trigger_share, plot_frontier, random_matched_rate, Comparison, CurvePoint, FrontierSeries,
    Metric, PairedRow, PlotRef, Table, VariantResult,
};
use adanav_run::Reasoning;

use super::main_table::{evaluated, Evaluated, MainRun};
use super::Study;

/// Budget rows reach at most this many calls per episode for the target comparison with
/// always (the "nearly always's SR at a tenth of its calls" claim is judged there).
pub const FEW_CALLS: f64 = 2.5;

fn copy(e: &Evaluated) -> Evaluated {
    Evaluated {
        row: e.row.clone(),
        records: e.records.clone(),
    }
}

/// The row of `rows` nearest to `calls` per episode by ratio (rows without calls left out).
fn nearest(rows: &[Evaluated], calls: f64) -> Option<&Evaluated> {
    nearest_by(rows, calls, |e| e.row.reasoning_calls_per_episode)
}

/// [`nearest`] over anything with a calls-per-episode figure.
fn nearest_by<T>(rows: &[T], calls: f64, calls_of: impl Fn(&T) -> f64) -> Option<&T> {
    let gap = |e: &T| (calls_of(e) / calls).ln().abs();
    rows.iter()
        .filter(|e| calls_of(e) > 0.0)
        .min_by(|a, b| gap(a).total_cmp(&gap(b)))
}

/// `rows` by calls per episode.
fn by_calls(rows: &[Evaluated]) -> Vec<&Evaluated> {
    let mut v: Vec<&Evaluated> = rows.iter().collect();
    v.sort_by(|a, b| {
        a.row
            .reasoning_calls_per_episode
            .total_cmp(&b.row.reasoning_calls_per_episode)
    });
    v
}

/// SR with its Wilson 95 % interval as a plot point at the row's calls per episode, in %.
fn point(r: &VariantResult) -> CurvePoint {
    let n = r.episodes as u64;
    let k = (r.sr * r.episodes as f64).round() as u64;
    let ci = wilson(k, n, 1.96);
    CurvePoint {
        x: r.reasoning_calls_per_episode,
        y: 100.0 * r.sr,
        lo: 100.0 * ci.lo,
        hi: 100.0 * ci.hi,
    }
}

/// Runs (or resumes) the frontier's rows on top of the main study; returns its table and
/// plot.
pub fn run_frontier(study: &mut Study, main: &MainRun) -> anyhow::Result<(Table, PlotRef)> {
    let fr = study.cfg.ablate.frontier.clone();
    let seed = study.cfg.seed;
    let take = |name: &str| -> anyhow::Result<Evaluated> {
        main.variants
            .iter()
            .find(|v| v.row.name == name)
            .map(copy)
            .with_context(|| format!("the main run has no {name} row"))
    };
    let base = take("base")?;
    let always = take("always")?;
    let prior = take("w/o RL")?;
    let ada = take("AdaNav")?;

    let mut intervals = Vec::new();
    for &k in &fr.intervals {
        if k == 0 {
            bail!("ablate.frontier.intervals: 0 is not an interval (use N >= 1 decision steps)");
        }
        let name = format!("interval-{k}");
        intervals.push(match take(&name) {
            Ok(e) => e,
            Err(_) => evaluated(
                study,
                &name,
                &format!("reasoning every {k} decision steps"),
                Reasoning::Every(k),
                None,
            )?,
        });
    }
    let intervals: Vec<Evaluated> = by_calls(&intervals).into_iter().map(copy).collect();

    let policy = study.policy(&main.train_dir, TriggerKind::AdaNav)?;
    let modes = study.cfg.train.modes.clone();
    let (mut budgeted, mut randoms) = (Vec::new(), Vec::new());
    for &b in &fr.budgets {
        if !(b.is_finite() && b > 0.0) {
            bail!("ablate.frontier.budgets: {b} is not a number of calls per episode > 0");
        }
        let name = format!("AdaNav-b{b}");
        let at = study.budget_point(&name, &policy, modes.clone(), b, fr.budget_episodes)?;
        let mut p = policy.clone();
        p.threshold = Some(at.threshold);
        let e = evaluated(
            study,
            &name,
            &format!(
                "AdaNav at a budget of {b} calls/episode: reasons when p_final's reasoning mass \
                 reaches {:.4}, chosen on {} val_seen episodes ({:.2} calls/episode there)",
                at.threshold, at.episodes, at.calls_per_episode
            ),
            Reasoning::None,
            Some(p),
        )?;
        let rate = random_matched_rate(&e.records);
        let r = evaluated(
            study,
            &format!("random-b{b}"),
            &format!("reasoning with probability {rate:.4} per decision ({name}'s rate)"),
            Reasoning::Random(rate),
            None,
        )?;
        budgeted.push(e);
        randoms.push(r);
    }

    // The fixed family: every interval and always, by calls.
    let mut fixed: Vec<Evaluated> = intervals.iter().map(copy).collect();
    fixed.push(copy(&always));
    let mut paired = Vec::new();
    let mut comparisons = Vec::new();
    let mut pair = |v: &Evaluated, against: &Evaluated| {
        if let Some(p) = PairedRow::of(
            (&v.row.name, &v.records),
            (&against.row.name, &against.records),
            seed,
        ) {
            paired.push(p);
        }
    };
    let triggers: Vec<&Evaluated> = randoms
        .iter()
        .chain([&prior])
        .chain(&budgeted)
        .chain([&ada])
        .collect();
    for &t in &triggers {
        pair(t, &base);
        let calls = t.row.reasoning_calls_per_episode;
        if calls > 0.0 {
            if let Some(m) = nearest(&fixed, calls) {
                pair(t, m);
            }
        }
    }
    for (b, r) in budgeted.iter().zip(&randoms) {
        pair(b, r);
    }
    for e in budgeted.iter().chain([&ada]) {
        let calls = e.row.reasoning_calls_per_episode;
        if let Some(m) = (calls > 0.0).then(|| nearest(&fixed, calls)).flatten() {
            comparisons.push(Comparison::delta(
                format!(
                    "{} SR vs {} (matched calls: {calls:.2} vs {:.2} per episode)",
                    e.row.name, m.row.name, m.row.reasoning_calls_per_episode
                ),
                Metric::Sr,
                &e.row,
                &m.row,
                None,
                Some(0.0),
            ));
        }
    }
    // Table 4 at matched rates: does a budget row reason in the episodes the base fails
    // more often than a random trigger at its rate?
    for (e, r) in budgeted.iter().zip(&randoms) {
        let step_bin = super::main_table::STEP_BIN;
        let (ours, theirs) = (
            hard_trigger_share(&e.records, &base.records, step_bin)?,
            hard_trigger_share(&r.records, &base.records, step_bin)?,
        );
        if theirs.triggers == 0 {
            continue;
        }
        let random_share = 100.0 * theirs.in_hard as f64 / theirs.triggers as f64;
        comparisons.push(Comparison::share(
            format!(
                "share of {}'s calls in base-failed episodes from decision step {} on (target: \
                 above {} at the same rate, {random_share:.1} %)",
                e.row.name, ours.first_step, r.row.name
            ),
            ours.in_hard,
            ours.triggers,
            None,
            Some(random_share),
        ));
    }
    // Nearly always's SR at a few calls: the best budget row within FEW_CALLS.
    if let Some(best) = budgeted
        .iter()
        .filter(|e| e.row.reasoning_calls_per_episode <= FEW_CALLS)
        .max_by(|a, b| a.row.sr.total_cmp(&b.row.sr))
    {
        comparisons.push(Comparison::delta(
            format!(
                "best AdaNav budget row at <= {FEW_CALLS} calls/episode ({}) SR vs always",
                best.row.name
            ),
            Metric::Sr,
            &best.row,
            &always.row,
            None,
            Some(-1.5),
        ));
    }

    // The plot.
    let series = |label: &str, rows: &[&Evaluated], joined: bool| FrontierSeries {
        label: label.into(),
        points: rows.iter().map(|e| point(&e.row)).collect(),
        joined,
    };
    let families = vec![
        series("fixed interval (every N), always", &by_calls(&fixed), true),
        series("AdaNav at a calls budget", &by_calls(&budgeted), true),
        series(
            "random at the budget rows' rates",
            &by_calls(&randoms),
            true,
        ),
        series("AdaNav, argmax", &[&ada], false),
        series("prior alone (w/o RL)", &[&prior], false),
    ];
    let b = point(&base.row);
    let n = base.records.len();
    let texts = study.cfg.reasoning_text;
    let text_note = if texts.is_oracle() {
        format!(
            " Reasoning texts: `{texts}`, the oracle's (privileged ground truth, a reasoner of \
             known value), not the model's."
        )
    } else {
        String::new()
    };
    let dir = study.dir.join(adanav_report::PLOTS_DIR);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let file = format!("{}/frontier.png", adanav_report::PLOTS_DIR);
    plot_frontier(
        &study.dir.join(&file),
        "SR against reasoning calls per episode",
        &families,
        Some((b.y, b.lo, b.hi)),
        &format!("{n} val_unseen episodes per point; bars and band: Wilson 95 %"),
    )?;
    let listing = families
        .iter()
        .flat_map(|s| {
            s.points
                .iter()
                .map(move |p| format!("{}: {:.1} % at {:.2}", s.label, p.y, p.x))
        })
        .collect::<Vec<_>>()
        .join("; ");
    let plot = PlotRef {
        file,
        title: "The SR-versus-calls frontier".into(),
        caption: format!(
            "Every operating point with its Wilson 95 % interval on a log axis of reasoning \
             calls per episode; the base ({:.1} %) as a band.{text_note} Points (SR at calls per \
             episode) — {listing}.",
            b.y
        ),
    };

    let mut rows = vec![copy(&base)];
    rows.extend(intervals.iter().map(copy));
    rows.push(copy(&always));
    rows.extend(randoms.iter().map(copy));
    rows.push(copy(&prior));
    rows.extend(budgeted.iter().map(copy));
    rows.push(copy(&ada));
    let table = Table {
        id: "frontier".into(),
        title: "SR against reasoning calls: fixed intervals, random, the prior and AdaNav at calls budgets".into(),
        caption: format!(
            "{n} val_unseen episodes per row. Budget thresholds chosen on the first {} val_seen \
             episodes. Each trigger is paired against the base and against the fixed row \
             nearest to it in calls per episode (by ratio); each budget row against the random \
             trigger at its rate.{text_note}",
            fr.budget_episodes
        ),
        comparisons,
        paired,
        rows: rows.into_iter().map(|e| e.row).collect(),
    };
    Ok((table, plot))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_matched_interval_is_the_nearest_by_ratio_and_never_a_row_without_calls() {
        let fixed = [
            ("none", 0.0),
            ("interval-40", 1.1),
            ("interval-20", 2.2),
            ("interval-10", 4.0),
        ];
        let name = |c: f64| nearest_by(&fixed, c, |r| r.1).map(|r| r.0);
        assert_eq!(name(2.0), Some("interval-20"));
        // By ratio: 1.6 is 1.45 x 1.1 and 2.2 / 1.6 = 1.375; 1.5 is 1.36 x 1.1 and 2.2 / 1.5 = 1.47.
        assert_eq!(name(1.6), Some("interval-20"));
        assert_eq!(name(1.5), Some("interval-40"));
        assert_eq!(name(0.1), Some("interval-40"));
        assert_eq!(name(30.0), Some("interval-10"));
        assert!(nearest_by(&fixed[..1], 1.0, |r| r.1).is_none());
    }
}
