//! The standard figure set of a run: Fig. 3 (entropy by step), Fig. 4a (reasoning calls per
//! trajectory), Fig. 4b (invocations by step and mode) and, given the base variant's
//! records, Table 4 by step (triggers in hard episodes from decision step 1 on, as in the
//! paper). Rates carry 95 % intervals: bands on Fig. 3, Wilson error bars on Table 4. Writes the PNGs under
//! `<dir>/plots/` and returns the [`PlotRef`]s (paths relative to `dir`, where
//! `results.md` lives) to add to the report with [`StudyReport::upsert_plot`](crate::StudyReport::upsert_plot).

use std::path::Path;

use adanav_eval::EpisodeRecord;

use crate::analytics::{
    entropy_by_step, hard_trigger_share, mode_by_step, reasoning_steps_histogram,
};
use crate::error::Result;
use crate::plots::{
    plot_entropy_by_step, plot_hard_share, plot_mode_by_step, plot_reasoning_histogram,
    MIN_STEP_COUNT,
};
use crate::results::PlotRef;

/// Folder of the plots inside a run directory.
pub const PLOTS_DIR: &str = "plots";

fn pct(v: Option<f64>) -> String {
    v.map_or("n/a".to_string(), |v| format!("{:.1}%", v * 100.0))
}

fn ci(i: Option<adanav_eval::stats::Interval>) -> String {
    i.map_or("n/a".to_string(), |i| {
        format!("[{:.1}%, {:.1}%]", 100.0 * i.lo, 100.0 * i.hi)
    })
}

/// Write the figure set for `records` of the variant `name` (scored) into `dir/plots/`,
/// step bins of `bin` decision steps; the hard-share plot only when `base` (the
/// no-reasoning variant's records on the same episodes) is given. File names start with
/// `prefix` (e.g. "" for the main variant, "random_" for another).
pub fn write_study_plots(
    dir: &Path,
    prefix: &str,
    name: &str,
    records: &[EpisodeRecord],
    base: Option<&[EpisodeRecord]>,
    bin: usize,
) -> Result<Vec<PlotRef>> {
    let file = |stem: &str| format!("{PLOTS_DIR}/{prefix}{stem}.png");
    let mut out = Vec::new();

    let curves = entropy_by_step(records)?;
    let f = file("entropy_by_step");
    plot_entropy_by_step(&dir.join(&f), &curves)?;
    out.push(PlotRef {
        file: f,
        title: format!("{name}: action entropy by decision step (Fig. 3)"),
        caption: format!(
            "Mean action entropy at each decision step over {} successful and {} failed \
             episodes, with 95 % bands (mean +- 1.96 standard errors of the episodes' \
             entropies at that step); only steps reached by at least {MIN_STEP_COUNT} \
             episodes are plotted.",
            curves.n_success, curves.n_failure
        ),
    });

    let hist = reasoning_steps_histogram(records);
    let f = file("reasoning_histogram");
    plot_reasoning_histogram(&dir.join(&f), &hist)?;
    out.push(PlotRef {
        file: f,
        title: format!("{name}: reasoning calls per trajectory (Fig. 4a)"),
        caption: format!(
            "Distribution of reasoning calls over {} episodes.",
            records.len()
        ),
    });

    let bins = mode_by_step(records, bin)?;
    let f = file("mode_by_step");
    plot_mode_by_step(&dir.join(&f), &bins)?;
    out.push(PlotRef {
        file: f,
        title: format!("{name}: reasoning invocations by step and mode (Fig. 4b)"),
        caption: format!("Invocations per bin of {bin} decision steps, stacked by mode."),
    });

    if let Some(base) = base {
        let share = hard_trigger_share(records, base, bin)?;
        let f = file("hard_share");
        plot_hard_share(&dir.join(&f), &share)?;
        out.push(PlotRef {
            file: f,
            title: format!("{name}: reasoning triggers in hard episodes (Table 4)"),
            caption: format!(
                "Hard episodes are the {} of {} the base variant failed; {} of {} triggers \
                 from decision step {} on ({}, Wilson 95 % {}) fall in them, against {} of \
                 those decision steps (the chance level). As in the paper, the {} triggers \
                 at step 0, which fire from the start-of-episode context alone, are left \
                 out. Error bars: Wilson 95 % per step bin.",
                share.hard_episodes,
                share.episodes,
                share.in_hard,
                share.triggers,
                share.first_step,
                pct(share.overall),
                ci(share.overall_ci95()),
                pct(share.chance),
                share.excluded_triggers,
            ),
        });
    }
    Ok(out)
}
