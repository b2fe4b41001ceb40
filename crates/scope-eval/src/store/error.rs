//! [`StoreError`], the errors of the result store, and the wrapper that names the store's path
//! on an SQLite error.

use std::path::{Path, PathBuf};

/// Errors of the result store. Every message ends with the store's path.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The file or its directory could not be read or created.
    #[error("cannot open result store: {source}: {path}")]
    Open {
        /// The store file.
        path: PathBuf,
        /// SQLite's error.
        source: rusqlite::Error,
    },
    /// The file could not be read to check its header.
    #[error("cannot read result store: {source}: {path}")]
    Io {
        /// The store file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file exists but is not an SQLite database (left untouched).
    #[error("not a result store: the file is not an SQLite database (left untouched): {path}")]
    NotSqlite {
        /// The file.
        path: PathBuf,
    },
    /// The file is an SQLite database of another application (left untouched).
    #[error(
        "not a result store: SQLite database with application_id {application_id:#010x} and \
         {tables} schema objects belongs to another application (left untouched): {path}"
    )]
    Foreign {
        /// The file.
        path: PathBuf,
        /// Its `PRAGMA application_id`.
        application_id: i32,
        /// Tables, indices, views and triggers it holds.
        tables: i64,
    },
    /// The store was written by a newer SCOPE-rs (left untouched).
    #[error(
        "result store has schema version {found}, newer than version {supported} of this build \
         (left untouched): {path}"
    )]
    NewerSchema {
        /// The file.
        path: PathBuf,
        /// The file's schema version.
        found: i32,
        /// The newest version this build reads.
        supported: i32,
    },
    /// `create_run` with an id that exists.
    #[error("run `{run_id}` already exists in result store {path}")]
    RunExists {
        /// The run.
        run_id: String,
        /// The store file.
        path: PathBuf,
    },
    /// No run with this id.
    #[error("unknown run `{run_id}` in result store {path}")]
    UnknownRun {
        /// The run.
        run_id: String,
        /// The store file.
        path: PathBuf,
    },
    /// The episode is already recorded for this run (nothing was written).
    #[error(
        "episode {episode_index} of run `{run_id}` is already recorded (nothing written) in \
         result store {path}"
    )]
    AlreadyRecorded {
        /// The run.
        run_id: String,
        /// The episode's queue index.
        episode_index: u32,
        /// The store file.
        path: PathBuf,
    },
    /// A record that contradicts itself (nothing was written).
    #[error("episode {episode_index}: {message} (nothing written) in result store {path}")]
    Inconsistent {
        /// The episode's queue index.
        episode_index: u32,
        /// What disagrees.
        message: String,
        /// The store file.
        path: PathBuf,
    },
    /// A stored value that cannot be decoded.
    #[error("bad value in {column}: {message} in result store {path}")]
    Decode {
        /// `table.column`.
        column: &'static str,
        /// What is wrong.
        message: String,
        /// The store file.
        path: PathBuf,
    },
    /// Any other SQLite failure.
    #[error("result store error: {source}: {path}")]
    Sqlite {
        /// The store file.
        path: PathBuf,
        /// SQLite's error.
        source: rusqlite::Error,
    },
}

/// Wraps an SQLite error with the store's path.
pub(super) fn sq(path: &Path) -> impl Fn(rusqlite::Error) -> StoreError + '_ {
    move |source| StoreError::Sqlite {
        path: path.to_owned(),
        source,
    }
}
