//! # adanav-report: the AdaNav study report
//!
//! Turns evaluation records ([`adanav_eval::EpisodeRecord`]) into what the paper shows:
//! results tables in the layout of Table 5 with 95 % intervals for SR, OS and SPL
//! ([`results`]), the analyses behind Fig. 3, Fig. 4 and Table 4 ([`analytics`]), their PNG plots ([`plots`]) and an animated GIF of
//! an episode with the egocentric view, the top-down map and the reasoning text ([`gif`]).
//! All text is drawn in the shipped DejaVu Sans font ([`font`]); every file is written
//! atomically.
#![deny(missing_docs)]

pub mod analytics;
pub mod error;
pub mod font;
pub mod gif;
pub mod markdown;
pub mod plots;
pub mod results;
pub mod study;

pub use analytics::{
    decision_steps, entropy_by_step, hard_trigger_share, hard_trigger_share_from, mode_by_step,
    random_matched_rate, reasoning_steps_histogram, EntropyCurves, HardBin, HardShare, ModeBin,
    StepStat, HARD_SHARE_FIRST_STEP,
};
pub use error::{ReportError, Result};
pub use gif::{episode_gif, GifEpisode, GifOptions};
pub use markdown::{render_md, write_results_md, RESULTS_MD};
pub use plots::{
    plot_curve, plot_entropy_by_step, plot_frontier, plot_hard_share, plot_mode_by_step,
    plot_reasoning_histogram, CurvePoint, FrontierSeries,
};
pub use results::{
    read_results_json, write_results_json, Comparison, DeltaOf, Metric, PairedRow, PlotRef,
    StudyReport, Table, ValueInterval, VariantResult, RESULTS_JSON, SPL_BOOTSTRAP_SEED,
};
pub use study::{write_study_plots, PLOTS_DIR};
