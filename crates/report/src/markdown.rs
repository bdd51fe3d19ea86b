//! `results.md`: the study report as Markdown, each table in the layout of the paper's
//! Table 5 (`Variant | NE | OS | SR | SPL | nDTW`, percentages with 1 decimal, NE in metres
//! with 2; OS, SR and SPL as `value [lo, hi]` with their 95 % intervals: Wilson for the
//! rates, the row's bootstrap interval for SPL) plus the reasoning cost columns, the variants' descriptions, the claims checked
//! against the paper and the plots embedded as images. Values that are not finite are
//! written as `n/a` (NaN) or `inf`, never as `NaN%`.

use std::fmt::Write as _;
use std::path::Path;

use crate::error::Result;
use crate::results::{write, StudyReport, VariantResult, RESULTS_JSON};

/// File name of the Markdown report in a run directory.
pub const RESULTS_MD: &str = "results.md";

/// A fraction as a percentage with 1 decimal; `n/a` when not finite.
fn pct(v: f64) -> String {
    if v.is_finite() {
        format!("{:.1}", v * 100.0)
    } else {
        "n/a".to_string()
    }
}

/// A number with `d` decimals; `inf` for +inf (an unreachable goal's NE), else `n/a`.
fn num(v: f64, d: usize) -> String {
    if v.is_finite() {
        format!("{v:.d$}")
    } else if v == f64::INFINITY {
        "inf".to_string()
    } else {
        "n/a".to_string()
    }
}

/// "N episodes per variant" or, when they differ, each variant's count.
fn episode_counts(rows: &[VariantResult]) -> String {
    match rows.first() {
        None => "No variants.".to_string(),
        Some(first) if rows.iter().all(|r| r.episodes == first.episodes) => {
            format!("{} episodes per variant.", first.episodes)
        }
        Some(_) => {
            let parts: Vec<String> = rows
                .iter()
                .map(|r| format!("{} {}", r.name, r.episodes))
                .collect();
            format!("Episodes: {}.", parts.join(", "))
        }
    }
}

/// A rate in percent with its 95 % Wilson interval (from the rate and its episode count).
fn rate_ci(rate: f64, episodes: usize) -> String {
    if !rate.is_finite() || episodes == 0 {
        return pct(rate);
    }
    let k = (rate * episodes as f64).round() as u64;
    let i = adanav_eval::stats::wilson(k, episodes as u64, adanav_eval::stats::Z95);
    format!("{} [{:.1}, {:.1}]", pct(rate), 100.0 * i.lo, 100.0 * i.hi)
}

/// A fraction in percent with an optional interval: `42.0 [39.1, 44.9]`.
fn pct_ci(v: f64, ci: Option<&adanav_eval::stats::Interval>) -> String {
    match ci {
        Some(i) if v.is_finite() && i.lo.is_finite() && i.hi.is_finite() => {
            format!("{} [{:.1}, {:.1}]", pct(v), 100.0 * i.lo, 100.0 * i.hi)
        }
        _ => pct(v),
    }
}

/// The Markdown text of `report` (what [`write_results_md`] writes).
pub fn render_md(report: &StudyReport) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# {}\n", report.title);
    let _ = writeln!(
        s,
        "Dataset `{}`, split `{}`, seed {}. The resolved config is the `config` field of \
         `{RESULTS_JSON}`.\n",
        report.dataset, report.split, report.seed
    );
    for t in &report.tables {
        // Tables read from an older results.json, or built without upsert_table, get
        // their comparisons' paired intervals here.
        let mut t = t.clone();
        t.attach_paired_intervals();
        let t = &t;
        let _ = writeln!(s, "## {}\n", t.title);
        let _ = writeln!(s, "{} {}\n", t.caption.trim(), episode_counts(&t.rows));
        if t.rows.iter().any(|r| r.spl_interval.is_some()) {
            let _ = writeln!(
                s,
                "OS, SR and SPL in percent as `value [95 % interval]`: Wilson for OS and SR, \
                 a percentile bootstrap of the mean ({} resamples) for SPL.\n",
                adanav_eval::stats::BOOTSTRAP_RESAMPLES
            );
        } else {
            s.push_str("OS and SR in percent as `value [95 % Wilson interval]`.\n\n");
        }
        s.push_str(
            "| Variant | NE↓ | OS↑ | SR↑ | SPL↑ | nDTW↑ | calls/ep | reasoning tok/ep | decisions/ep | wall ms/ep |\n",
        );
        s.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
        for r in &t.rows {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                r.name.replace('|', "/"),
                num(r.ne, 2),
                rate_ci(r.os, r.episodes),
                rate_ci(r.sr, r.episodes),
                pct_ci(r.spl, r.spl_interval.as_ref()),
                pct(r.ndtw),
                num(r.reasoning_calls_per_episode, 2),
                num(r.reasoning_tokens_per_episode, 1),
                num(r.decision_steps_per_episode, 1),
                num(r.wall_ms_per_episode, 0),
            );
        }
        s.push('\n');
        for r in &t.rows {
            let modes: Vec<String> = r
                .calls_by_mode
                .iter()
                .filter(|(_, &v)| v > 0.0)
                .map(|(m, v)| format!("{} {}", m.name(), num(*v, 2)))
                .collect();
            let modes = if modes.is_empty() {
                String::new()
            } else {
                format!(" Calls/ep by mode: {}.", modes.join(", "))
            };
            let _ = writeln!(s, "- **{}**: {}{modes}", r.name, r.description.trim());
        }
        if !t.paired.is_empty() {
            s.push_str(
                "\nPaired on the same episodes (95 % intervals: Wilson for SR / OS and a \
                 bootstrap for SPL above, paired bootstrap here; McNemar's exact test on \
                 success, the sign test on SPL):\n\n",
            );
            s.push_str(
                "| Variant | vs | episodes | ΔSR | ΔOS | ΔSPL | gained / lost | z | p | SPL sign p |\n",
            );
            s.push_str("|---|---|---:|---|---|---|---|---:|---:|---:|\n");
            for p in &t.paired {
                let c = &p.stats;
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {} | {} | {} | {} / {} | {:.2} | {} | {} |",
                    p.variant.replace('|', "/"),
                    p.against.replace('|', "/"),
                    c.episodes,
                    c.sr_diff.points(),
                    c.os_diff.points(),
                    c.spl_diff.points(),
                    c.mcnemar.b_only,
                    c.mcnemar.a_only,
                    c.mcnemar.z,
                    adanav_eval::stats::format_p(c.mcnemar.p),
                    adanav_eval::stats::format_p(c.spl_sign.p),
                );
            }
        }
        if !t.comparisons.is_empty() {
            s.push_str("\nCompared with the paper:\n\n");
            for c in &t.comparisons {
                let _ = writeln!(s, "- {}", c.render());
            }
        }
        s.push('\n');
    }
    if !report.plots.is_empty() {
        s.push_str("## Plots\n\n");
        for p in &report.plots {
            let _ = writeln!(
                s,
                "### {}\n\n![{}]({})\n\n{}\n",
                p.title,
                p.title,
                p.file,
                p.caption.trim()
            );
        }
    }
    s
}

/// Write `dir/results.md` atomically.
pub fn write_results_md(dir: &Path, report: &StudyReport) -> Result<()> {
    write(&dir.join(RESULTS_MD), render_md(report).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::results::tests::report;

    #[test]
    fn markdown_has_finite_rows_and_na_for_nan() {
        let dir = tempfile::tempdir().unwrap();
        let r = report();
        write_results_md(dir.path(), &r).unwrap();
        let md = std::fs::read_to_string(dir.path().join(RESULTS_MD)).unwrap();
        assert!(md.contains("| Variant | NE↓ | OS↑ | SR↑ | SPL↑ | nDTW↑ | calls/ep"));
        assert!(
            md.contains(
                "| AdaNav | 1.50 | 100.0 [34.2, 100.0] | 100.0 [34.2, 100.0] | 50.0 [50.0, 50.0] | 60.0 | 1.00 | 20.0 | 4.0 | 100 |"
            ),
            "{md}"
        );
        assert!(
            md.contains("| base | 3.50 | 100.0 [34.2, 100.0] | 50.0 [9.5, 90.5] | 25.0 [0.0, 50.0] | 60.0 | 0.00 | 0.0 | 4.0 | 100 |"),
            "{md}"
        );
        assert!(md.contains("2 episodes per variant."));
        assert!(
            md.contains(
                "- AdaNav SR vs base: +50.0 points (paper: +10.7; target >= +10.0: met (point \
                 estimate, no interval))"
            ),
            "{md}"
        );
        assert!(md.contains("![Entropy](entropy_by_step.png)"));
        assert!(
            !md.contains("NaN") && !md.contains("| inf") && !md.contains("n/a"),
            "{md}"
        );

        // Rows without an SPL interval (older results.json) show the plain mean.
        let mut old = r.clone();
        for row in &mut old.tables[0].rows {
            row.spl_interval = None;
        }
        let md = render_md(&old);
        assert!(md.contains("| 50.0 [9.5, 90.5] | 25.0 | 60.0 |"), "{md}");
        assert!(md.contains("OS and SR in percent as `value [95 % Wilson interval]`."));

        let mut bad = r.clone();
        bad.tables[0].rows[0].spl = f64::NAN;
        bad.tables[0].rows[0].ne = f64::INFINITY;
        let md = render_md(&bad);
        assert!(
            md.contains("| base | inf | 100.0 [34.2, 100.0] | 50.0 [9.5, 90.5] | n/a |"),
            "{md}"
        );
        assert!(!md.contains("NaN"));
    }

    #[test]
    fn paired_rows_pair_by_episode_and_render_with_their_tests() {
        use crate::results::tests::rec;
        use crate::results::PairedRow;
        // Base solves a, b; the variant b, c, d (listed in another order): gained c, d,
        // lost a; McNemar p = 2 * P(X <= 1 | 3) = 1.
        let base = vec![
            rec("a", 1.0, 1.0, 0),
            rec("b", 1.0, 1.0, 0),
            rec("c", 0.0, 5.0, 0),
            rec("d", 0.0, 5.0, 0),
        ];
        let var = vec![
            rec("d", 1.0, 1.0, 2),
            rec("c", 1.0, 1.0, 2),
            rec("b", 1.0, 1.0, 2),
            rec("a", 0.0, 5.0, 2),
        ];
        let p = PairedRow::of(("always", &var), ("base", &base), 0).unwrap();
        assert_eq!(p.stats.episodes, 4);
        assert_eq!((p.stats.mcnemar.b_only, p.stats.mcnemar.a_only), (2, 1));
        assert!((p.stats.mcnemar.p - 1.0).abs() < 1e-12);
        assert!((p.stats.sr_diff.estimate - 0.25).abs() < 1e-12);
        assert!(PairedRow::of(("x", &var[..0]), ("base", &base), 0).is_none());
        let mut r = report();
        r.tables[0].paired = vec![p];
        let md = render_md(&r);
        assert!(md.contains("| always | base | 4 | +25.0 ["), "{md}");
        assert!(md.contains("| 2 / 1 | 0.58 | 1.0000 |"), "{md}");
        // A comparison of AdaNav against base gets the matching paired row's interval when
        // rendered, even when the table was not stored with upsert_table.
        let ab = PairedRow::of(("AdaNav", &var), ("base", &base), 0).unwrap();
        let i = ab.stats.sr_diff.scaled(100.0);
        r.tables[0].paired.push(ab);
        let md = render_md(&r);
        let line = format!(
            "- AdaNav SR vs base: +50.0 [{:+.1}, {:+.1}] points (paired bootstrap 95 % over 4 \
             episodes, paired estimate +25.0; paper: +10.7; target >= +10.0: ",
            i.lo, i.hi
        );
        assert!(md.contains(&line), "{line}\n{md}");
    }
}
