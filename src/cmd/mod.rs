//! The subcommands. Each module owns one command group and only calls library crates.

pub mod bench;
pub mod bench_cluster;
pub mod config;
pub mod episodes;
pub mod eval;
pub mod habitat;
pub mod metrics;
pub mod report;
pub mod scene;
pub mod serve;
pub mod telemetry;
pub mod transcript;
pub mod vlm_sim;
pub mod worker;

use scope_core::ScopeConfig;
use std::path::Path;

/// A failed command: the error with its context, and the exit code it maps to.
#[derive(Debug)]
pub struct Failure {
    /// What went wrong, with context.
    pub error: anyhow::Error,
    /// `2` for bad input, `1` for a failure while working.
    pub code: u8,
}

/// Result of a command.
pub type CmdResult<T = ()> = Result<T, Failure>;

/// Marks an error as caused by bad input (exit code 2).
pub fn bad_input(error: impl Into<anyhow::Error>) -> Failure {
    Failure {
        error: error.into(),
        code: 2,
    }
}

/// Marks an error as a failure while working (exit code 1).
pub fn failed(error: impl Into<anyhow::Error>) -> Failure {
    Failure {
        error: error.into(),
        code: 1,
    }
}

/// Adds context to a result and classifies its error.
pub trait Classify<T> {
    /// Bad input, with a context line.
    fn input_ctx(self, ctx: impl FnOnce() -> String) -> CmdResult<T>;
    /// Failure while working, with a context line.
    fn work_ctx(self, ctx: impl FnOnce() -> String) -> CmdResult<T>;
}

impl<T, E> Classify<T> for Result<T, E>
where
    E: Into<anyhow::Error>,
{
    fn input_ctx(self, ctx: impl FnOnce() -> String) -> CmdResult<T> {
        self.map_err(|e| bad_input(e.into().context(ctx())))
    }
    fn work_ctx(self, ctx: impl FnOnce() -> String) -> CmdResult<T> {
        self.map_err(|e| failed(e.into().context(ctx())))
    }
}

/// Opens an existing result store (one that does not exist is bad input, never created).
///
/// # Errors
/// Bad input naming the file when it is missing or not a result store.
pub fn open_existing_store(db: &Path) -> CmdResult<scope_eval::store::Store> {
    if !db.exists() {
        return Err(bad_input(anyhow::anyhow!(
            "result store {} does not exist",
            db.display()
        )));
    }
    scope_eval::store::Store::open(db)
        .input_ctx(|| format!("cannot use result store {}", db.display()))
}

/// Resolves defaults ← `--config` file ← `--set` overrides.
pub fn load_config(file: Option<&Path>, sets: &[String]) -> CmdResult<ScopeConfig> {
    ScopeConfig::load(file, sets).input_ctx(|| "invalid configuration".to_owned())
}
