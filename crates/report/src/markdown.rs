//! `results.md`: the study report as Markdown, each table in the layout of the paper's
//! Table 5 (`Variant | NE | OS | SR | SPL | nDTW`, percentages with 1 decimal, NE in metres
//! with 2) plus the reasoning cost columns, the variants' descriptions, the claims checked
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
        let _ = writeln!(s, "## {}\n", t.title);
        let _ = writeln!(s, "{} {}\n", t.caption.trim(), episode_counts(&t.rows));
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
                pct(r.os),
                pct(r.sr),
                pct(r.spl),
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
                "| AdaNav | 1.50 | 100.0 | 100.0 | 50.0 | 60.0 | 1.00 | 20.0 | 4.0 | 100 |"
            ),
            "{md}"
        );
        assert!(
            md.contains("| base | 3.50 | 100.0 | 50.0 | 25.0 | 60.0 | 0.00 | 0.0 | 4.0 | 100 |"),
            "{md}"
        );
        assert!(md.contains("2 episodes per variant."));
        assert!(
            md.contains("- AdaNav SR vs base: +50.0 points (paper: +10.7; target >= +10.0: met)")
        );
        assert!(md.contains("![Entropy](entropy_by_step.png)"));
        assert!(
            !md.contains("NaN") && !md.contains("| inf") && !md.contains("n/a"),
            "{md}"
        );

        let mut bad = r.clone();
        bad.tables[0].rows[0].spl = f64::NAN;
        bad.tables[0].rows[0].ne = f64::INFINITY;
        let md = render_md(&bad);
        assert!(md.contains("| base | inf | 100.0 | 50.0 | n/a |"), "{md}");
        assert!(!md.contains("NaN"));
    }
}
