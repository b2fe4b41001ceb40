//! Evaluation of SCOPE-rs runs: the metrics of METHOD.md §10, statistics over seeds and the
//! SQLite result store.
//!
//! - [`metrics`]: SR and SPL (overall, per goal type, success-by-snapshot), LLM-Match and
//!   LLM-SPL, ECE with its reliability table, VLM calls/tokens/cost per episode. Pure functions
//!   over the records of `scope-runtime`; never NaN.
//! - [`judge`] and [`blind`]: the A-EQA judge's marks through the VLM gateway, and the blind
//!   answers (question only, no images) that score the questions the agent left unanswered.
//! - [`evaluation`]: everything above over a run's episodes in one `async` call
//!   ([`evaluation::evaluate`]), on the caller's runtime, as `metrics.json` holds it.
//! - [`stats`]: mean ± sample standard deviation over seeds, Student's and Welch's unpaired
//!   two-tailed t-tests, and the paired statistics over episodes: the paired t-test, Wilcoxon's
//!   signed-rank test and the paired bootstrap CI of the mean difference.
//! - [`compare`]: variants compared episode by episode: per-episode scores keyed by (scene,
//!   episode id), averaged over the runs that share an episode, and the paired statistics of a
//!   variant against a base.
//! - [`store`]: the result store (SQLite in WAL mode): runs, episodes, subtasks, decisions and
//!   VLM exchanges; one transaction per episode, so a crash leaves whole episodes only and a run
//!   can be resumed from [`store::Store::finished_episodes`].
//!
//! How to use it: open a [`store::Store`], `create_run`, `record_episode` as episodes finish,
//! then read `episodes(run_id)` back and pass them to [`evaluation::evaluate`] (or feed the
//! subtasks to [`metrics`] directly). Reports, plots and the CLI wiring live above this crate.
#![warn(missing_docs)]

pub mod blind;
pub mod compare;
pub mod episode_page;
pub mod evaluation;
pub mod judge;
pub mod metrics;
pub mod report;
pub mod stats;
pub mod store;
