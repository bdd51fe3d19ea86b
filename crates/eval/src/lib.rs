//! # adanav-eval: VLN-CE metrics with the reference semantics
//!
//! Main types:
//! - [`EpisodeRecord`]: one record per episode for eval, training and reports.
//! - [`EpisodeMeasures`]: NE, SR, OS, SPL, TL, steps, oracle NE, nDTW and SDTW with habitat's
//!   reset / update lifecycle (definitions and references in [`measures`]).
//! - [`DtwVariant`]: exact DTW or the fastdtw 0.3.4 (`radius = 1`) reproduction VLN-CE uses.
//! - [`Aggregation`]: VLN-CE, NaVid or NaVILA averaging over episodes.
//! - [`score_files`] / [`score`]: score VLN-CE r2r inference trajectories against an episodes
//!   file and its gt file; [`ScoreReport`] renders the table and the JSON.
//!
//! ```
//! use adanav_eval::{EpisodeMeasures, EuclideanGoal, MeasureConfig};
//! let goal = EuclideanGoal::new(vec![[2.0, 0.0, 0.0]]);
//! let gt = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
//! let mut m = EpisodeMeasures::reset(&goal, &gt, MeasureConfig::default(), gt[0]);
//! m.step(gt[1], false);
//! m.step(gt[2], false);
//! m.step(gt[2], true); // STOP counts as a step
//! let v = m.metrics();
//! assert_eq!((v.success, v.spl, v.ndtw, v.steps_taken), (1.0, 1.0, 1.0, 3.0));
//! ```
#![deny(missing_docs)]

pub mod aggregate;
pub mod distance;
pub mod dtw;
pub mod error;
pub mod geodesic;
pub mod measures;
pub mod missing;
pub mod record;
pub mod score;
pub mod score_report;
pub mod stats;

pub use aggregate::{aggregate, Aggregate, Aggregation, MetricMean};
pub use distance::{ConstantDistance, DistanceKind, EuclideanGoal, GoalDistance};
pub use dtw::{dtw_exact, fastdtw, DtwVariant};
pub use error::{EvalError, Result};
pub use measures::{EpisodeMeasures, MeasureConfig};
pub use record::{EpisodeMetrics, EpisodeRecord, ReasoningMode, StepRecord};
pub use score::{score, score_files, MissingPolicy, ScoreConfig, Trajectories, TrajectoryEntry};
pub use score_report::ScoreReport;
