//! The result store: one SQLite file (WAL mode, `synchronous = NORMAL`) holding runs, their
//! episodes, subtasks, decisions and VLM exchanges.
//!
//! Shape and guarantees:
//!
//! - The file is marked as ours by `PRAGMA application_id` ([`APPLICATION_ID`]) and versioned by
//!   `PRAGMA user_version` ([`SCHEMA_VERSION`], mirrored in the `meta` table). [`Store::open`]
//!   checks an existing file through a read-only connection first: a file that is not SQLite,
//!   an SQLite database of another application, or a newer schema is refused with an error
//!   naming the path, and such a file is never modified.
//! - [`Store::record_episode`] writes an episode row, its subtasks, their decisions and the
//!   episode's VLM exchanges in ONE immediate transaction: a crash or an error leaves either the
//!   whole episode or nothing. An episode is recorded at most once per run; a second
//!   `record_episode` of the same `(run, episode)` is an error ([`StoreError::AlreadyRecorded`]),
//!   never a silent overwrite — the scheduler must not double-record, and resume skips
//!   [`Store::finished_episodes`].
//! - [`Store::episodes`] reads the records back exactly as written (floats are stored as SQLite
//!   REALs; trajectories and VLM accounts as JSON with round-trip float formatting).
//!
//! Enum values (`benchmark`, `goal_type`, `end_reason`, statuses) are stored as their serde
//! (kebab-case) names, so the file is readable with plain `sqlite3`.

use rusqlite::{Connection, ErrorCode, OpenFlags, OptionalExtension, Transaction, params};
use scope_runtime::record::{
    DecisionRow, EpisodeRecord, EpisodeStatus, SubtaskEnd, SubtaskRecord, VlmUsage,
};
use scope_runtime::spec::{Benchmark, GoalKindTag};
use serde::{Deserialize, Serialize, de::DeserializeOwned};
use sha2::{Digest, Sha256};
use std::collections::BTreeSet;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// `PRAGMA application_id` of a SCOPE-rs result store (the ASCII bytes `SCPE`).
pub const APPLICATION_ID: i32 = 0x5343_5045;

/// Schema version this build writes and reads (`PRAGMA user_version`).
pub const SCHEMA_VERSION: i32 = 1;

/// How long a write waits for another connection's lock before failing.
const BUSY_TIMEOUT: Duration = Duration::from_secs(10);

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS runs (
    run_id          TEXT PRIMARY KEY,
    created_at      INTEGER NOT NULL,
    config_toml     TEXT NOT NULL,
    config_hash     TEXT NOT NULL,
    project_version TEXT NOT NULL,
    seed            INTEGER NOT NULL,
    variant         TEXT NOT NULL,
    benchmark       TEXT NOT NULL,
    status          TEXT NOT NULL,
    plan            TEXT NOT NULL DEFAULT '{}'
);
CREATE TABLE IF NOT EXISTS episodes (
    run_id        TEXT NOT NULL REFERENCES runs(run_id) ON DELETE CASCADE,
    episode_index INTEGER NOT NULL,
    episode_id    TEXT NOT NULL,
    scene         TEXT NOT NULL,
    benchmark     TEXT NOT NULL,
    status        TEXT NOT NULL,
    reason        TEXT,
    steps         INTEGER NOT NULL,
    wall_s        REAL NOT NULL,
    map_bytes     INTEGER NOT NULL,
    PRIMARY KEY (run_id, episode_index)
);
CREATE TABLE IF NOT EXISTS subtasks (
    run_id           TEXT NOT NULL,
    episode_index    INTEGER NOT NULL,
    subtask          INTEGER NOT NULL,
    goal_type        TEXT NOT NULL,
    goal             TEXT NOT NULL,
    success          INTEGER,
    spl              REAL,
    d_gt_m           REAL,
    final_distance_m REAL,
    path_m           REAL NOT NULL,
    steps            INTEGER NOT NULL,
    budget           INTEGER NOT NULL,
    end_reason       TEXT NOT NULL,
    chosen_instance  INTEGER,
    chosen_correct   INTEGER,
    final_confidence REAL,
    forced           INTEGER NOT NULL,
    answer           TEXT,
    reference_answer TEXT,
    trajectory_json  TEXT NOT NULL,
    agent_map_png    BLOB,
    vlm_json         TEXT NOT NULL,
    PRIMARY KEY (run_id, episode_index, subtask),
    FOREIGN KEY (run_id, episode_index) REFERENCES episodes(run_id, episode_index)
        ON DELETE CASCADE
);
CREATE TABLE IF NOT EXISTS decisions (
    run_id        TEXT NOT NULL,
    episode_index INTEGER NOT NULL,
    subtask       INTEGER NOT NULL,
    seq           INTEGER NOT NULL,
    step          INTEGER NOT NULL,
    attempt       INTEGER NOT NULL,
    choice        TEXT NOT NULL,
    confidence    REAL,
    verdict       TEXT,
    reason        TEXT NOT NULL,
    potentials_json TEXT NOT NULL DEFAULT '[]',
    PRIMARY KEY (run_id, episode_index, subtask, seq),
    FOREIGN KEY (run_id, episode_index, subtask)
        REFERENCES subtasks(run_id, episode_index, subtask) ON DELETE CASCADE
);
CREATE TABLE IF NOT EXISTS vlm_exchanges (
    run_id            TEXT NOT NULL,
    episode_index     INTEGER NOT NULL,
    seq               INTEGER NOT NULL,
    kind              TEXT NOT NULL,
    latency_s         REAL NOT NULL,
    prompt_tokens     INTEGER NOT NULL,
    completion_tokens INTEGER NOT NULL,
    status            TEXT NOT NULL,
    response_text     TEXT NOT NULL,
    image_hashes_json TEXT NOT NULL,
    PRIMARY KEY (run_id, episode_index, seq),
    FOREIGN KEY (run_id, episode_index) REFERENCES episodes(run_id, episode_index)
        ON DELETE CASCADE
);
CREATE TABLE IF NOT EXISTS run_metrics (
    run_id       TEXT PRIMARY KEY REFERENCES runs(run_id) ON DELETE CASCADE,
    metrics_json TEXT NOT NULL
);
";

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

/// The state of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunStatus {
    /// Submitted to the daemon, waiting for a free slot.
    Queued,
    /// Created, episodes being recorded.
    Running,
    /// Every episode recorded.
    Finished,
    /// Stopped by an error.
    Failed,
    /// Stopped by the user.
    Cancelled,
}

impl RunStatus {
    /// The name (`queued`, `running`, `finished`, `failed`, `cancelled`), as stored.
    pub fn as_str(self) -> &'static str {
        match self {
            RunStatus::Queued => "queued",
            RunStatus::Running => "running",
            RunStatus::Finished => "finished",
            RunStatus::Failed => "failed",
            RunStatus::Cancelled => "cancelled",
        }
    }
}

/// One row of `runs`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunRow {
    /// Unique run id.
    pub run_id: String,
    /// Creation time (seconds since the Unix epoch, UTC).
    pub created_at_unix_s: i64,
    /// The resolved configuration (TOML text, `ScopeConfig::to_toml`).
    pub config_toml: String,
    /// SHA-256 of `config_toml`, lower-case hex ([`config_hash`]).
    pub config_hash: String,
    /// SCOPE-rs version that made the run.
    pub project_version: String,
    /// Seed of the run.
    pub seed: u64,
    /// Method variant (`scope`, `3dmem`, ...).
    pub variant: String,
    /// Benchmark.
    pub benchmark: Benchmark,
    /// State.
    pub status: RunStatus,
    /// What the run executes, as JSON chosen by the caller (the episode source, the output
    /// directory): what `--resume` needs to rebuild the same queue.
    pub plan: String,
}

impl RunRow {
    /// A new `Running` run created now, with the config hash and this crate's version filled in.
    pub fn new(
        run_id: impl Into<String>,
        config_toml: impl Into<String>,
        seed: u64,
        variant: impl Into<String>,
        benchmark: Benchmark,
    ) -> Self {
        let config_toml = config_toml.into();
        let created_at_unix_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| i64::try_from(d.as_secs()).unwrap_or(i64::MAX))
            .unwrap_or(0);
        Self {
            run_id: run_id.into(),
            created_at_unix_s,
            config_hash: config_hash(&config_toml),
            config_toml,
            project_version: env!("CARGO_PKG_VERSION").to_owned(),
            seed,
            variant: variant.into(),
            benchmark,
            status: RunStatus::Running,
            plan: "{}".to_owned(),
        }
    }
}

/// SHA-256 of a configuration's TOML text, lower-case hex (64 characters).
pub fn config_hash(config_toml: &str) -> String {
    let digest = Sha256::digest(config_toml.as_bytes());
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// One VLM exchange of an episode, as the driver recorded it (the rows of `vlm_exchanges`).
pub use scope_runtime::record::ExchangeRecord as Exchange;

/// An open result store.
#[derive(Debug)]
pub struct Store {
    conn: Connection,
    path: PathBuf,
}

/// Wraps an SQLite error with the store's path.
fn sq(path: &Path) -> impl Fn(rusqlite::Error) -> StoreError + '_ {
    move |source| StoreError::Sqlite {
        path: path.to_owned(),
        source,
    }
}

fn is_not_a_db(e: &rusqlite::Error) -> bool {
    e.sqlite_error_code() == Some(ErrorCode::NotADatabase)
}

/// What the read-only look at an existing file found.
struct Existing {
    application_id: i32,
    user_version: i32,
    objects: i64,
}

/// Checks an existing, non-empty file without modifying it: the SQLite magic by reading the
/// header bytes, then the pragmas through a read-only connection (which never writes or
/// checkpoints).
fn inspect(path: &Path) -> Result<Existing, StoreError> {
    let mut header = [0u8; 16];
    let mut f = std::fs::File::open(path).map_err(|source| StoreError::Io {
        path: path.to_owned(),
        source,
    })?;
    let mut got = 0;
    while got < header.len() {
        match f.read(&mut header[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(source) => {
                return Err(StoreError::Io {
                    path: path.to_owned(),
                    source,
                });
            }
        }
    }
    if got < header.len() || &header != b"SQLite format 3\0" {
        return Err(StoreError::NotSqlite {
            path: path.to_owned(),
        });
    }
    drop(f);
    let map = |source: rusqlite::Error| {
        if is_not_a_db(&source) {
            StoreError::NotSqlite {
                path: path.to_owned(),
            }
        } else {
            StoreError::Open {
                path: path.to_owned(),
                source,
            }
        }
    };
    let ro = Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(map)?;
    let application_id: i32 = ro
        .pragma_query_value(None, "application_id", |r| r.get(0))
        .map_err(map)?;
    let user_version: i32 = ro
        .pragma_query_value(None, "user_version", |r| r.get(0))
        .map_err(map)?;
    let objects: i64 = ro
        .query_row("SELECT count(*) FROM sqlite_master", [], |r| r.get(0))
        .map_err(map)?;
    Ok(Existing {
        application_id,
        user_version,
        objects,
    })
}

fn enum_name<T: Serialize>(v: &T) -> String {
    match serde_json::to_value(v) {
        Ok(serde_json::Value::String(s)) => s,
        // Every enum stored here is a unit enum with kebab-case names.
        Ok(other) => other.to_string(),
        Err(e) => e.to_string(),
    }
}

fn u32_col(path: &Path, column: &'static str, v: i64) -> Result<u32, StoreError> {
    u32::try_from(v).map_err(|_| StoreError::Decode {
        column,
        message: format!("{v} is not a u32"),
        path: path.to_owned(),
    })
}

fn json_col<T: DeserializeOwned>(
    path: &Path,
    column: &'static str,
    text: &str,
) -> Result<T, StoreError> {
    serde_json::from_str(text).map_err(|e| StoreError::Decode {
        column,
        message: e.to_string(),
        path: path.to_owned(),
    })
}

fn enum_col<T: DeserializeOwned>(
    path: &Path,
    column: &'static str,
    name: String,
) -> Result<T, StoreError> {
    serde_json::from_value(serde_json::Value::String(name)).map_err(|e| StoreError::Decode {
        column,
        message: e.to_string(),
        path: path.to_owned(),
    })
}

fn to_json<T: Serialize>(path: &Path, column: &'static str, v: &T) -> Result<String, StoreError> {
    serde_json::to_string(v).map_err(|e| StoreError::Decode {
        column,
        message: format!("cannot encode: {e}"),
        path: path.to_owned(),
    })
}

impl Store {
    /// Opens the store at `path`, creating it (and its schema) when the file does not exist or
    /// is empty.
    ///
    /// # Errors
    /// [`StoreError::NotSqlite`], [`StoreError::Foreign`] or [`StoreError::NewerSchema`] for a
    /// file that is not ours (the file is not modified); [`StoreError::Open`] when the file or
    /// its directory cannot be opened or created (missing or read-only directory);
    /// [`StoreError::Sqlite`] when creating the schema fails.
    pub fn open(path: impl AsRef<Path>) -> Result<Store, StoreError> {
        let path = path.as_ref().to_owned();
        let non_empty = std::fs::metadata(&path)
            .map(|m| m.len() > 0)
            .unwrap_or(false);
        if non_empty {
            let e = inspect(&path)?;
            let ours = e.application_id == APPLICATION_ID;
            let blank = e.application_id == 0 && e.objects == 0;
            if !ours && !blank {
                return Err(StoreError::Foreign {
                    path,
                    application_id: e.application_id,
                    tables: e.objects,
                });
            }
            if ours && e.user_version > SCHEMA_VERSION {
                return Err(StoreError::NewerSchema {
                    path,
                    found: e.user_version,
                    supported: SCHEMA_VERSION,
                });
            }
        }
        let conn = Connection::open_with_flags(
            &path,
            OpenFlags::SQLITE_OPEN_READ_WRITE
                | OpenFlags::SQLITE_OPEN_CREATE
                | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(|source| StoreError::Open {
            path: path.clone(),
            source,
        })?;
        let mut store = Store { conn, path };
        store.init()?;
        tracing::debug!(path = %store.path.display(), "result store open");
        Ok(store)
    }

    /// Sets the pragmas and creates the schema (idempotent).
    fn init(&mut self) -> Result<(), StoreError> {
        let path = self.path.clone();
        let open_err = |source| StoreError::Open {
            path: path.clone(),
            source,
        };
        let c = &mut self.conn;
        c.busy_timeout(BUSY_TIMEOUT).map_err(open_err)?;
        // Identity first, in the rollback-journal mode of a fresh file, so the main file's
        // header carries it even if the process dies before the first WAL checkpoint.
        let app: i32 = c
            .pragma_query_value(None, "application_id", |r| r.get(0))
            .map_err(open_err)?;
        if app != APPLICATION_ID {
            c.pragma_update(None, "application_id", APPLICATION_ID)
                .map_err(open_err)?;
        }
        let version: i32 = c
            .pragma_query_value(None, "user_version", |r| r.get(0))
            .map_err(open_err)?;
        let mode: String = c
            .pragma_update_and_check(None, "journal_mode", "WAL", |r| r.get(0))
            .map_err(open_err)?;
        if !mode.eq_ignore_ascii_case("wal") {
            tracing::warn!(path = %path.display(), mode, "result store is not in WAL mode");
        }
        c.pragma_update(None, "synchronous", "NORMAL")
            .map_err(open_err)?;
        c.pragma_update(None, "foreign_keys", true)
            .map_err(open_err)?;
        let tx = c.transaction().map_err(sq(&path))?;
        tx.execute_batch(SCHEMA).map_err(sq(&path))?;
        // Stores made before the potentials were recorded lack the column: add it (old rows
        // read back with no potentials).
        let has_potentials: bool = tx
            .query_row(
                "SELECT count(*) FROM pragma_table_info('decisions') WHERE name = 'potentials_json'",
                [],
                |r| r.get::<_, i64>(0),
            )
            .map_err(sq(&path))?
            > 0;
        let has_maps: bool = tx
            .query_row(
                "SELECT count(*) FROM pragma_table_info('subtasks') WHERE name = 'agent_map_png'",
                [],
                |r| r.get::<_, i64>(0),
            )
            .map_err(sq(&path))?
            > 0;
        if !has_maps {
            tx.execute_batch("ALTER TABLE subtasks ADD COLUMN agent_map_png BLOB")
                .map_err(sq(&path))?;
        }
        if !has_potentials {
            tx.execute_batch(
                "ALTER TABLE decisions ADD COLUMN potentials_json TEXT NOT NULL DEFAULT '[]'",
            )
            .map_err(sq(&path))?;
        }
        if version < SCHEMA_VERSION {
            // Version 1 is the first schema: nothing to migrate from.
            tx.pragma_update(None, "user_version", SCHEMA_VERSION)
                .map_err(sq(&path))?;
        }
        tx.execute(
            "INSERT INTO meta(key, value) VALUES ('schema_version', ?1)
             ON CONFLICT(key) DO UPDATE SET value = excluded.value",
            params![SCHEMA_VERSION.to_string()],
        )
        .map_err(sq(&path))?;
        tx.execute(
            "INSERT OR IGNORE INTO meta(key, value) VALUES ('created_by', ?1)",
            params![format!("scope-eval {}", env!("CARGO_PKG_VERSION"))],
        )
        .map_err(sq(&path))?;
        tx.commit().map_err(sq(&path))
    }

    /// The store's file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Adds a run.
    ///
    /// # Errors
    /// [`StoreError::RunExists`] when the id is taken; [`StoreError::Sqlite`].
    pub fn create_run(&mut self, run: &RunRow) -> Result<(), StoreError> {
        let path = self.path.clone();
        let tx = self.conn.transaction().map_err(sq(&path))?;
        let exists: Option<i64> = tx
            .query_row(
                "SELECT 1 FROM runs WHERE run_id = ?1",
                params![run.run_id],
                |r| r.get(0),
            )
            .optional()
            .map_err(sq(&path))?;
        if exists.is_some() {
            return Err(StoreError::RunExists {
                run_id: run.run_id.clone(),
                path,
            });
        }
        tx.execute(
            "INSERT INTO runs(run_id, created_at, config_toml, config_hash, project_version, seed,
                              variant, benchmark, status, plan)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
            params![
                run.run_id,
                run.created_at_unix_s,
                run.config_toml,
                run.config_hash,
                run.project_version,
                run.seed.cast_signed(),
                run.variant,
                enum_name(&run.benchmark),
                enum_name(&run.status),
                run.plan,
            ],
        )
        .map_err(sq(&path))?;
        tx.commit().map_err(sq(&path))
    }

    fn run_from_row(&self, r: &rusqlite::Row<'_>) -> Result<RunRow, StoreError> {
        let path = &self.path;
        let seed: i64 = r.get(5).map_err(sq(path))?;
        Ok(RunRow {
            run_id: r.get(0).map_err(sq(path))?,
            created_at_unix_s: r.get(1).map_err(sq(path))?,
            config_toml: r.get(2).map_err(sq(path))?,
            config_hash: r.get(3).map_err(sq(path))?,
            project_version: r.get(4).map_err(sq(path))?,
            seed: seed.cast_unsigned(),
            variant: r.get(6).map_err(sq(path))?,
            benchmark: enum_col(path, "runs.benchmark", r.get(7).map_err(sq(path))?)?,
            status: enum_col(path, "runs.status", r.get(8).map_err(sq(path))?)?,
            plan: r.get(9).map_err(sq(path))?,
        })
    }

    const RUN_COLUMNS: &'static str = "run_id, created_at, config_toml, config_hash, \
        project_version, seed, variant, benchmark, status, plan";

    /// The run `run_id`.
    ///
    /// # Errors
    /// [`StoreError::UnknownRun`]; [`StoreError::Decode`] for a corrupt row.
    pub fn run(&self, run_id: &str) -> Result<RunRow, StoreError> {
        let mut st = self
            .conn
            .prepare_cached(&format!(
                "SELECT {} FROM runs WHERE run_id = ?1",
                Self::RUN_COLUMNS
            ))
            .map_err(sq(&self.path))?;
        let mut rows = st.query(params![run_id]).map_err(sq(&self.path))?;
        match rows.next().map_err(sq(&self.path))? {
            Some(r) => self.run_from_row(r),
            None => Err(StoreError::UnknownRun {
                run_id: run_id.to_owned(),
                path: self.path.clone(),
            }),
        }
    }

    /// Every run, oldest first (ties by id).
    ///
    /// # Errors
    /// [`StoreError::Sqlite`], [`StoreError::Decode`].
    pub fn list_runs(&self) -> Result<Vec<RunRow>, StoreError> {
        let mut st = self
            .conn
            .prepare_cached(&format!(
                "SELECT {} FROM runs ORDER BY created_at, run_id",
                Self::RUN_COLUMNS
            ))
            .map_err(sq(&self.path))?;
        let mut rows = st.query([]).map_err(sq(&self.path))?;
        let mut out = Vec::new();
        while let Some(r) = rows.next().map_err(sq(&self.path))? {
            out.push(self.run_from_row(r)?);
        }
        Ok(out)
    }

    /// Sets a run's status.
    ///
    /// # Errors
    /// [`StoreError::UnknownRun`]; [`StoreError::Sqlite`].
    pub fn set_run_status(&mut self, run_id: &str, status: RunStatus) -> Result<(), StoreError> {
        let n = self
            .conn
            .execute(
                "UPDATE runs SET status = ?2 WHERE run_id = ?1",
                params![run_id, enum_name(&status)],
            )
            .map_err(sq(&self.path))?;
        if n == 0 {
            return Err(StoreError::UnknownRun {
                run_id: run_id.to_owned(),
                path: self.path.clone(),
            });
        }
        Ok(())
    }

    /// Stores (or replaces) the metrics of `run_id` as JSON (computed when the run finished).
    ///
    /// # Errors
    /// [`StoreError::UnknownRun`]; [`StoreError::Sqlite`].
    pub fn set_run_metrics(&mut self, run_id: &str, metrics_json: &str) -> Result<(), StoreError> {
        self.run(run_id)?;
        self.conn
            .execute(
                "INSERT INTO run_metrics (run_id, metrics_json) VALUES (?1, ?2)
                 ON CONFLICT(run_id) DO UPDATE SET metrics_json = excluded.metrics_json",
                params![run_id, metrics_json],
            )
            .map_err(sq(&self.path))?;
        Ok(())
    }

    /// The metrics JSON of `run_id`, if stored.
    ///
    /// # Errors
    /// [`StoreError::UnknownRun`]; [`StoreError::Sqlite`].
    pub fn run_metrics(&self, run_id: &str) -> Result<Option<String>, StoreError> {
        self.run(run_id)?;
        self.conn
            .query_row(
                "SELECT metrics_json FROM run_metrics WHERE run_id = ?1",
                params![run_id],
                |r| r.get(0),
            )
            .optional()
            .map_err(sq(&self.path))
    }

    /// Records a finished or failed episode with its subtasks, their decisions and the
    /// episode's VLM exchanges, in one transaction. Returns after the commit (durable up to
    /// `synchronous = NORMAL`: a power cut may lose the last commits, never half an episode).
    ///
    /// # Errors
    /// [`StoreError::UnknownRun`]; [`StoreError::AlreadyRecorded`] when `(run_id,
    /// episode.index)` is already stored (nothing is written — recording twice is a bug of the
    /// caller); [`StoreError::Inconsistent`] when a subtask names another episode or scene, or
    /// two subtasks share an index; [`StoreError::Sqlite`] (e.g. two exchanges with the same
    /// `seq`). On any error nothing of the episode is stored.
    pub fn record_episode(
        &mut self,
        run_id: &str,
        episode: &EpisodeRecord,
        exchanges: &[Exchange],
    ) -> Result<(), StoreError> {
        let path = self.path.clone();
        let tx = self
            .conn
            .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)
            .map_err(sq(&path))?;
        write_episode(&tx, &path, run_id, episode, exchanges)?;
        tx.commit().map_err(sq(&path))?;
        tracing::debug!(run_id, episode = episode.index, "episode recorded");
        Ok(())
    }

    /// Queue indices of the episodes recorded for `run_id` — finished and failed alike (a
    /// failure is a result); what a resumed run skips.
    ///
    /// # Errors
    /// [`StoreError::UnknownRun`]; [`StoreError::Sqlite`].
    pub fn finished_episodes(&self, run_id: &str) -> Result<BTreeSet<u32>, StoreError> {
        self.run(run_id)?;
        let mut st = self
            .conn
            .prepare_cached("SELECT episode_index FROM episodes WHERE run_id = ?1")
            .map_err(sq(&self.path))?;
        let mut rows = st.query(params![run_id]).map_err(sq(&self.path))?;
        let mut out = BTreeSet::new();
        while let Some(r) = rows.next().map_err(sq(&self.path))? {
            let i: i64 = r.get(0).map_err(sq(&self.path))?;
            out.insert(u32_col(&self.path, "episodes.episode_index", i)?);
        }
        Ok(out)
    }

    /// Every episode of `run_id`, by queue index, with its subtasks (by index) and their
    /// decisions (in recorded order) — equal to what [`Store::record_episode`] was given.
    ///
    /// # Errors
    /// [`StoreError::UnknownRun`]; [`StoreError::Decode`] for a corrupt value;
    /// [`StoreError::Sqlite`].
    pub fn episodes(&self, run_id: &str) -> Result<Vec<EpisodeRecord>, StoreError> {
        self.run(run_id)?;
        let path = &self.path;
        let e = sq(path);
        let mut st = self
            .conn
            .prepare_cached(
                "SELECT episode_index, episode_id, scene, benchmark, status, reason, steps,
                        wall_s, map_bytes
                 FROM episodes WHERE run_id = ?1 ORDER BY episode_index",
            )
            .map_err(&e)?;
        let mut rows = st.query(params![run_id]).map_err(&e)?;
        let mut out = Vec::new();
        while let Some(r) = rows.next().map_err(&e)? {
            let status: String = r.get(4).map_err(&e)?;
            let reason: Option<String> = r.get(5).map_err(&e)?;
            let status = match (status.as_str(), reason) {
                ("finished", None) => EpisodeStatus::Finished,
                ("failed", Some(reason)) => EpisodeStatus::Failed(reason),
                (s, reason) => {
                    return Err(StoreError::Decode {
                        column: "episodes.status",
                        message: format!("status `{s}` with reason {reason:?}"),
                        path: path.clone(),
                    });
                }
            };
            let map_bytes: i64 = r.get(8).map_err(&e)?;
            out.push(EpisodeRecord {
                index: u32_col(path, "episodes.episode_index", r.get(0).map_err(&e)?)?,
                id: r.get(1).map_err(&e)?,
                scene: r.get(2).map_err(&e)?,
                benchmark: enum_col(path, "episodes.benchmark", r.get(3).map_err(&e)?)?,
                status,
                subtasks: Vec::new(),
                exchanges: Vec::new(),
                steps: u32_col(path, "episodes.steps", r.get(6).map_err(&e)?)?,
                wall_s: r.get(7).map_err(&e)?,
                map_bytes: usize::try_from(map_bytes).map_err(|_| StoreError::Decode {
                    column: "episodes.map_bytes",
                    message: format!("{map_bytes} is not a size"),
                    path: path.clone(),
                })?,
            });
        }
        for ep in &mut out {
            ep.subtasks = self.subtasks(run_id, ep)?;
            ep.exchanges = self.exchanges(run_id, ep.index)?;
        }
        Ok(out)
    }

    fn subtasks(&self, run_id: &str, ep: &EpisodeRecord) -> Result<Vec<SubtaskRecord>, StoreError> {
        let path = &self.path;
        let e = sq(path);
        let mut st = self
            .conn
            .prepare_cached(
                "SELECT subtask, goal_type, goal, success, spl, d_gt_m, final_distance_m, path_m,
                        steps, budget, end_reason, chosen_instance, chosen_correct,
                        final_confidence, forced, answer, reference_answer, trajectory_json,
                        vlm_json, agent_map_png
                 FROM subtasks WHERE run_id = ?1 AND episode_index = ?2 ORDER BY subtask",
            )
            .map_err(&e)?;
        let mut rows = st.query(params![run_id, ep.index]).map_err(&e)?;
        let mut out = Vec::new();
        while let Some(r) = rows.next().map_err(&e)? {
            let subtask: i64 = r.get(0).map_err(&e)?;
            let chosen: Option<i64> = r.get(11).map_err(&e)?;
            let trajectory: String = r.get(17).map_err(&e)?;
            let vlm: String = r.get(18).map_err(&e)?;
            let end: SubtaskEnd = enum_col(path, "subtasks.end_reason", r.get(10).map_err(&e)?)?;
            let goal_type: GoalKindTag =
                enum_col(path, "subtasks.goal_type", r.get(1).map_err(&e)?)?;
            out.push(SubtaskRecord {
                episode_index: ep.index,
                episode_id: ep.id.clone(),
                scene: ep.scene.clone(),
                subtask: usize::try_from(subtask).map_err(|_| StoreError::Decode {
                    column: "subtasks.subtask",
                    message: format!("{subtask} is not an index"),
                    path: path.clone(),
                })?,
                goal_type,
                goal: r.get(2).map_err(&e)?,
                success: r.get(3).map_err(&e)?,
                spl: r.get(4).map_err(&e)?,
                d_gt_m: r.get::<_, Option<f64>>(5).map_err(&e)?.map(|v| v as f32),
                final_distance_m: r.get::<_, Option<f64>>(6).map_err(&e)?.map(|v| v as f32),
                path_m: r.get::<_, f64>(7).map_err(&e)? as f32,
                steps: u32_col(path, "subtasks.steps", r.get(8).map_err(&e)?)?,
                budget: u32_col(path, "subtasks.budget", r.get(9).map_err(&e)?)?,
                end,
                chosen_instance: chosen
                    .map(|c| u32_col(path, "subtasks.chosen_instance", c))
                    .transpose()?,
                chosen_correct: r.get(12).map_err(&e)?,
                final_confidence: r.get::<_, Option<f64>>(13).map_err(&e)?.map(|v| v as f32),
                forced: r.get(14).map_err(&e)?,
                answer: r.get(15).map_err(&e)?,
                reference_answer: r.get(16).map_err(&e)?,
                trajectory: json_col(path, "subtasks.trajectory_json", &trajectory)?,
                decisions: Vec::new(),
                vlm: json_col::<VlmUsage>(path, "subtasks.vlm_json", &vlm)?,
                agent_map_png: r.get(19).map_err(&e)?,
            });
        }
        let mut st = self
            .conn
            .prepare_cached(
                "SELECT subtask, step, attempt, choice, confidence, verdict, reason, potentials_json
                 FROM decisions WHERE run_id = ?1 AND episode_index = ?2
                 ORDER BY subtask, seq",
            )
            .map_err(&e)?;
        let mut rows = st.query(params![run_id, ep.index]).map_err(&e)?;
        while let Some(r) = rows.next().map_err(&e)? {
            let subtask: i64 = r.get(0).map_err(&e)?;
            let row = DecisionRow {
                step: u32_col(path, "decisions.step", r.get(1).map_err(&e)?)?,
                attempt: u32_col(path, "decisions.attempt", r.get(2).map_err(&e)?)?,
                choice: r.get(3).map_err(&e)?,
                confidence: r.get::<_, Option<f64>>(4).map_err(&e)?.map(|v| v as f32),
                verdict: r.get(5).map_err(&e)?,
                reason: r.get(6).map_err(&e)?,
                potentials: json_col::<Vec<(u32, f32)>>(
                    path,
                    "decisions.potentials_json",
                    &r.get::<_, String>(7).map_err(&e)?,
                )?,
            };
            // The foreign key guarantees the subtask row exists.
            if let Some(s) = out
                .iter_mut()
                .find(|s| i64::try_from(s.subtask).is_ok_and(|i| i == subtask))
            {
                s.decisions.push(row);
            }
        }
        Ok(out)
    }

    /// The VLM exchanges recorded with an episode, by `seq` (empty for an unknown episode).
    ///
    /// # Errors
    /// [`StoreError::Sqlite`], [`StoreError::Decode`].
    pub fn exchanges(&self, run_id: &str, episode_index: u32) -> Result<Vec<Exchange>, StoreError> {
        let path = &self.path;
        let e = sq(path);
        let mut st = self
            .conn
            .prepare_cached(
                "SELECT seq, kind, latency_s, prompt_tokens, completion_tokens, status,
                        response_text, image_hashes_json
                 FROM vlm_exchanges WHERE run_id = ?1 AND episode_index = ?2 ORDER BY seq",
            )
            .map_err(&e)?;
        let mut rows = st.query(params![run_id, episode_index]).map_err(&e)?;
        let mut out = Vec::new();
        while let Some(r) = rows.next().map_err(&e)? {
            let hashes: String = r.get(7).map_err(&e)?;
            let prompt: i64 = r.get(3).map_err(&e)?;
            let completion: i64 = r.get(4).map_err(&e)?;
            out.push(Exchange {
                seq: u32_col(path, "vlm_exchanges.seq", r.get(0).map_err(&e)?)?,
                kind: r.get(1).map_err(&e)?,
                latency_s: r.get(2).map_err(&e)?,
                prompt_tokens: prompt.cast_unsigned(),
                completion_tokens: completion.cast_unsigned(),
                status: r.get(5).map_err(&e)?,
                response_text: r.get(6).map_err(&e)?,
                image_hashes: json_col(path, "vlm_exchanges.image_hashes_json", &hashes)?,
            });
        }
        Ok(out)
    }

    /// Runs `PRAGMA integrity_check`: `true` when SQLite answers `ok`.
    ///
    /// # Errors
    /// [`StoreError::Sqlite`] when the check cannot run.
    pub fn integrity_check(&self) -> Result<bool, StoreError> {
        let mut st = self
            .conn
            .prepare("PRAGMA integrity_check")
            .map_err(sq(&self.path))?;
        let mut rows = st.query([]).map_err(sq(&self.path))?;
        let mut ok = true;
        let mut any = false;
        while let Some(r) = rows.next().map_err(sq(&self.path))? {
            any = true;
            let line: String = r.get(0).map_err(sq(&self.path))?;
            if line != "ok" {
                tracing::warn!(path = %self.path.display(), problem = line, "integrity check");
                ok = false;
            }
        }
        Ok(ok && any)
    }
}

/// Writes one episode inside `tx` (the caller commits).
fn write_episode(
    tx: &Transaction<'_>,
    path: &Path,
    run_id: &str,
    ep: &EpisodeRecord,
    exchanges: &[Exchange],
) -> Result<(), StoreError> {
    let e = sq(path);
    let run: Option<i64> = tx
        .query_row(
            "SELECT 1 FROM runs WHERE run_id = ?1",
            params![run_id],
            |r| r.get(0),
        )
        .optional()
        .map_err(&e)?;
    if run.is_none() {
        return Err(StoreError::UnknownRun {
            run_id: run_id.to_owned(),
            path: path.to_owned(),
        });
    }
    let done: Option<i64> = tx
        .query_row(
            "SELECT 1 FROM episodes WHERE run_id = ?1 AND episode_index = ?2",
            params![run_id, ep.index],
            |r| r.get(0),
        )
        .optional()
        .map_err(&e)?;
    if done.is_some() {
        return Err(StoreError::AlreadyRecorded {
            run_id: run_id.to_owned(),
            episode_index: ep.index,
            path: path.to_owned(),
        });
    }
    let mut seen = BTreeSet::new();
    for s in &ep.subtasks {
        let bad = if s.episode_index != ep.index {
            Some(format!(
                "subtask {} has episode index {}",
                s.subtask, s.episode_index
            ))
        } else if s.episode_id != ep.id {
            Some(format!(
                "subtask {} names episode `{}`",
                s.subtask, s.episode_id
            ))
        } else if s.scene != ep.scene {
            Some(format!("subtask {} names scene `{}`", s.subtask, s.scene))
        } else if !seen.insert(s.subtask) {
            Some(format!("subtask index {} appears twice", s.subtask))
        } else {
            None
        };
        if let Some(message) = bad {
            return Err(StoreError::Inconsistent {
                episode_index: ep.index,
                message,
                path: path.to_owned(),
            });
        }
    }
    let (status, reason) = match &ep.status {
        EpisodeStatus::Finished => ("finished", None),
        EpisodeStatus::Failed(r) => ("failed", Some(r.as_str())),
    };
    let map_bytes = i64::try_from(ep.map_bytes).unwrap_or(i64::MAX);
    tx.execute(
        "INSERT INTO episodes(run_id, episode_index, episode_id, scene, benchmark, status, reason,
                              steps, wall_s, map_bytes)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
        params![
            run_id,
            ep.index,
            ep.id,
            ep.scene,
            enum_name(&ep.benchmark),
            status,
            reason,
            ep.steps,
            ep.wall_s,
            map_bytes
        ],
    )
    .map_err(&e)?;
    let mut sub = tx
        .prepare_cached(
            "INSERT INTO subtasks(run_id, episode_index, subtask, goal_type, goal, success, spl,
                                  d_gt_m, final_distance_m, path_m, steps, budget, end_reason,
                                  chosen_instance, chosen_correct, final_confidence, forced,
                                  answer, reference_answer, trajectory_json, vlm_json,
                                  agent_map_png)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17,
                     ?18, ?19, ?20, ?21, ?22)",
        )
        .map_err(&e)?;
    let mut dec = tx
        .prepare_cached(
            "INSERT INTO decisions(run_id, episode_index, subtask, seq, step, attempt, choice,
                                   confidence, verdict, reason, potentials_json)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
        )
        .map_err(&e)?;
    for s in &ep.subtasks {
        let subtask = i64::try_from(s.subtask).unwrap_or(i64::MAX);
        sub.execute(params![
            run_id,
            ep.index,
            subtask,
            enum_name(&s.goal_type),
            s.goal,
            s.success,
            s.spl,
            s.d_gt_m.map(f64::from),
            s.final_distance_m.map(f64::from),
            f64::from(s.path_m),
            s.steps,
            s.budget,
            enum_name(&s.end),
            s.chosen_instance,
            s.chosen_correct,
            s.final_confidence.map(f64::from),
            s.forced,
            s.answer,
            s.reference_answer,
            to_json(path, "subtasks.trajectory_json", &s.trajectory)?,
            to_json(path, "subtasks.vlm_json", &s.vlm)?,
            s.agent_map_png,
        ])
        .map_err(&e)?;
        for (seq, d) in s.decisions.iter().enumerate() {
            dec.execute(params![
                run_id,
                ep.index,
                subtask,
                i64::try_from(seq).unwrap_or(i64::MAX),
                d.step,
                d.attempt,
                d.choice,
                d.confidence.map(f64::from),
                d.verdict,
                d.reason,
                to_json(path, "decisions.potentials_json", &d.potentials)?,
            ])
            .map_err(&e)?;
        }
    }
    let mut ex = tx
        .prepare_cached(
            "INSERT INTO vlm_exchanges(run_id, episode_index, seq, kind, latency_s, prompt_tokens,
                                       completion_tokens, status, response_text,
                                       image_hashes_json)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
        )
        .map_err(&e)?;
    for x in exchanges {
        ex.execute(params![
            run_id,
            ep.index,
            x.seq,
            x.kind,
            x.latency_s,
            x.prompt_tokens.cast_signed(),
            x.completion_tokens.cast_signed(),
            x.status,
            x.response_text,
            to_json(path, "vlm_exchanges.image_hashes_json", &x.image_hashes)?,
        ])
        .map_err(&e)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::tests::rec;
    use proptest::prelude::*;
    use std::time::Instant;

    fn run_row(id: &str) -> RunRow {
        RunRow::new(
            id,
            "[agent]\nhfov_deg = 120.0\n",
            7,
            "scope",
            Benchmark::Goat,
        )
    }

    fn subtask(ep: u32, i: usize) -> SubtaskRecord {
        let mut s = rec(
            GoalKindTag::Object,
            Some(i.is_multiple_of(2)),
            Some(0.1 * i as f64),
            Some(3),
        );
        s.episode_index = ep;
        s.episode_id = format!("ep-{ep}");
        s.scene = "house-0".into();
        s.subtask = i;
        s
    }

    fn episode(index: u32, subtasks: usize) -> EpisodeRecord {
        EpisodeRecord {
            index,
            id: format!("ep-{index}"),
            scene: "house-0".into(),
            benchmark: Benchmark::Goat,
            status: EpisodeStatus::Finished,
            subtasks: (0..subtasks).map(|i| subtask(index, i)).collect(),
            steps: 11,
            wall_s: 1.25,
            map_bytes: 123_456,
            exchanges: Vec::new(),
        }
    }

    fn exchange(seq: u32) -> Exchange {
        Exchange {
            seq,
            kind: "potential".into(),
            latency_s: 0.731,
            prompt_tokens: 1234,
            completion_tokens: 56,
            status: "ok".into(),
            response_text: "Potential: 4.5\nbecause ✓".into(),
            image_hashes: vec!["ab12".into(), "cd34".into()],
        }
    }

    /// `ep` as the store reads it back after recording it with `xs`: with those exchanges.
    fn with_exchanges(mut ep: EpisodeRecord, xs: &[Exchange]) -> EpisodeRecord {
        ep.exchanges = xs.to_vec();
        ep
    }

    fn tmp() -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("results.sqlite");
        (dir, path)
    }

    /// A varied, awkward episode: failed, Unicode, every optional both set and unset.
    fn awkward_episode() -> EpisodeRecord {
        let mut ep = episode(3, 3);
        ep.status = EpisodeStatus::Failed("policy actor panicked: «index out of range»".into());
        ep.wall_s = 0.1 + 0.2;
        ep.map_bytes = usize::MAX >> 2;
        let s = &mut ep.subtasks[1];
        s.goal_type = GoalKindTag::Question;
        s.goal = "What colour is the sofa? 🛋️ 'quoted' \"double\"".into();
        s.success = None;
        s.spl = None;
        s.d_gt_m = None;
        s.final_distance_m = None;
        s.path_m = 1.0e-7;
        s.end = SubtaskEnd::Answered;
        s.chosen_instance = None;
        s.chosen_correct = None;
        s.final_confidence = None;
        s.forced = true;
        s.answer = Some("grey".into());
        s.reference_answer = Some("light grey".into());
        s.trajectory = vec![];
        s.decisions.push(DecisionRow {
            step: 3,
            attempt: 2,
            choice: "malformed: no choice line".into(),
            confidence: None,
            verdict: Some("reject".into()),
            reason: String::new(),
            potentials: vec![(1, 3.25), (4, -0.5)],
        });
        s.vlm.calls.insert("decision-eqa".into(), 4);
        s.vlm.failed.insert("decision-eqa".into(), 1);
        s.vlm.prompt_tokens = u64::from(u32::MAX) * 3;
        s.vlm.cost_usd = 0.1 + 0.7;
        s.vlm.latency_s = 1.0 / 3.0;
        s.vlm.critical_s = 2.0 / 7.0;
        ep.subtasks[2].end = SubtaskEnd::AttemptsExhausted;
        ep.subtasks[2].decisions.clear();
        ep.subtasks[2].trajectory = vec![[f32::MIN_POSITIVE, -0.0, 1.0e30], [0.1, 0.2, 0.3]];
        ep
    }

    #[test]
    fn a_store_from_before_the_potentials_column_is_upgraded_in_place() {
        let (_dir, path) = tmp();
        {
            let mut store = Store::open(&path).unwrap();
            store.create_run(&run_row("old")).unwrap();
            store
                .conn
                .execute_batch("ALTER TABLE decisions DROP COLUMN potentials_json")
                .unwrap();
        }
        let mut store = Store::open(&path).unwrap();
        let ep = awkward_episode();
        store.record_episode("old", &ep, &[]).unwrap();
        let back = store.episodes("old").unwrap();
        assert_eq!(
            back[0].subtasks[1].decisions[1].potentials,
            [(1, 3.25), (4, -0.5)]
        );
        assert!(store.integrity_check().unwrap());
    }

    #[test]
    fn round_trip_and_reopen() {
        let (_dir, path) = tmp();
        let mut store = Store::open(&path).unwrap();
        let run = run_row("r1");
        store.create_run(&run).unwrap();
        assert_eq!(store.run("r1").unwrap(), run);
        assert_eq!(run.config_hash.len(), 64);
        let a = awkward_episode();
        let b = episode(0, 2);
        store
            .record_episode("r1", &a, &[exchange(0), exchange(1)])
            .unwrap();
        store.record_episode("r1", &b, &[]).unwrap();
        // Read back by queue index, equal to what was written.
        let a_back = with_exchanges(a.clone(), &[exchange(0), exchange(1)]);
        assert_eq!(
            store.episodes("r1").unwrap(),
            vec![b.clone(), a_back.clone()]
        );
        assert_eq!(
            store.finished_episodes("r1").unwrap(),
            BTreeSet::from([0, 3])
        );
        assert_eq!(
            store.exchanges("r1", 3).unwrap(),
            vec![exchange(0), exchange(1)]
        );
        assert!(store.exchanges("r1", 0).unwrap().is_empty());
        assert!(store.integrity_check().unwrap());
        drop(store);
        // Survives closing and reopening.
        let store = Store::open(&path).unwrap();
        assert_eq!(store.episodes("r1").unwrap(), vec![b, a_back]);
        assert_eq!(store.list_runs().unwrap(), vec![run]);
        let mode: String = store
            .conn
            .pragma_query_value(None, "journal_mode", |r| r.get(0))
            .unwrap();
        assert_eq!(mode, "wal");
        let sync: i64 = store
            .conn
            .pragma_query_value(None, "synchronous", |r| r.get(0))
            .unwrap();
        assert_eq!(sync, 1, "synchronous = NORMAL");
        let schema: String = store
            .conn
            .query_row(
                "SELECT value FROM meta WHERE key = 'schema_version'",
                [],
                |r| r.get(0),
            )
            .unwrap();
        assert_eq!(schema, SCHEMA_VERSION.to_string());
    }

    #[test]
    fn runs_are_unique_listed_and_updatable() {
        let (_dir, path) = tmp();
        let mut store = Store::open(&path).unwrap();
        let mut r2 = run_row("b");
        r2.created_at_unix_s = 10;
        r2.seed = u64::MAX;
        r2.benchmark = Benchmark::Aeqa;
        let mut r1 = run_row("a");
        r1.created_at_unix_s = 20;
        store.create_run(&r2).unwrap();
        store.create_run(&r1).unwrap();
        assert!(matches!(
            store.create_run(&run_row("a")),
            Err(StoreError::RunExists { run_id, .. }) if run_id == "a"
        ));
        assert_eq!(store.list_runs().unwrap(), vec![r2.clone(), r1.clone()]);
        store.set_run_status("a", RunStatus::Cancelled).unwrap();
        assert_eq!(store.run("a").unwrap().status, RunStatus::Cancelled);
        assert_eq!(store.run("b").unwrap().seed, u64::MAX);
        assert_eq!(
            config_hash(""),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
    }

    #[test]
    fn unknown_run_everywhere() {
        let (_dir, path) = tmp();
        let mut store = Store::open(&path).unwrap();
        let unknown = |r: Result<(), StoreError>| {
            let err = r.unwrap_err();
            assert!(matches!(&err, StoreError::UnknownRun { run_id, .. } if run_id == "nope"));
            assert!(
                err.to_string().ends_with(&path.display().to_string()),
                "{err}"
            );
        };
        unknown(store.run("nope").map(|_| ()));
        unknown(store.episodes("nope").map(|_| ()));
        unknown(store.finished_episodes("nope").map(|_| ()));
        unknown(store.set_run_status("nope", RunStatus::Finished));
        unknown(store.record_episode("nope", &episode(0, 1), &[]));
        // The failed record left no orphan rows.
        let n: i64 = store
            .conn
            .query_row("SELECT count(*) FROM episodes", [], |r| r.get(0))
            .unwrap();
        assert_eq!(n, 0);
    }

    #[test]
    fn double_record_is_an_error_and_changes_nothing() {
        let (_dir, path) = tmp();
        let mut store = Store::open(&path).unwrap();
        store.create_run(&run_row("r")).unwrap();
        let first = episode(5, 2);
        store.record_episode("r", &first, &[exchange(0)]).unwrap();
        let mut second = episode(5, 4);
        second.wall_s = 99.0;
        let err = store
            .record_episode("r", &second, &[exchange(0)])
            .unwrap_err();
        assert!(
            matches!(
                err,
                StoreError::AlreadyRecorded {
                    episode_index: 5,
                    ..
                }
            ),
            "{err}"
        );
        assert_eq!(
            store.episodes("r").unwrap(),
            vec![with_exchanges(first, &[exchange(0)])]
        );
        assert_eq!(store.exchanges("r", 5).unwrap().len(), 1);
        // The same index in another run is a different episode.
        store.create_run(&run_row("r2")).unwrap();
        store.record_episode("r2", &second, &[]).unwrap();
        assert_eq!(store.finished_episodes("r2").unwrap(), BTreeSet::from([5]));
    }

    #[test]
    fn inconsistent_subtasks_are_refused() {
        let (_dir, path) = tmp();
        let mut store = Store::open(&path).unwrap();
        store.create_run(&run_row("r")).unwrap();
        let mut ep = episode(1, 2);
        ep.subtasks[1].episode_id = "other".into();
        assert!(matches!(
            store.record_episode("r", &ep, &[]),
            Err(StoreError::Inconsistent { .. })
        ));
        let mut ep = episode(1, 2);
        ep.subtasks[1].subtask = 0;
        assert!(matches!(
            store.record_episode("r", &ep, &[]),
            Err(StoreError::Inconsistent { .. })
        ));
        assert!(store.finished_episodes("r").unwrap().is_empty());
    }

    #[test]
    fn uncommitted_or_failed_transactions_leave_nothing() {
        let (_dir, path) = tmp();
        let mut store = Store::open(&path).unwrap();
        store.create_run(&run_row("r")).unwrap();
        {
            let p = store.path.clone();
            let tx = store.conn.transaction().unwrap();
            write_episode(&tx, &p, "r", &episode(0, 3), &[exchange(0)]).unwrap();
            // Dropped without commit: rolled back.
        }
        assert!(store.finished_episodes("r").unwrap().is_empty());
        assert!(store.episodes("r").unwrap().is_empty());
        // A failure after the episode, subtask and decision rows were written (two exchanges
        // with the same seq) rolls the whole episode back.
        let err = store
            .record_episode("r", &episode(0, 3), &[exchange(0), exchange(0)])
            .unwrap_err();
        assert!(matches!(err, StoreError::Sqlite { .. }), "{err}");
        for table in ["episodes", "subtasks", "decisions", "vlm_exchanges"] {
            let n: i64 = store
                .conn
                .query_row(&format!("SELECT count(*) FROM {table}"), [], |r| r.get(0))
                .unwrap();
            assert_eq!(n, 0, "{table}");
        }
        // And the episode can then be recorded for real.
        store
            .record_episode("r", &episode(0, 3), &[exchange(0)])
            .unwrap();
        assert_eq!(store.finished_episodes("r").unwrap(), BTreeSet::from([0]));
        drop(store);
        // Not even a reopened connection sees the rolled-back work.
        let store = Store::open(&path).unwrap();
        assert_eq!(
            store.episodes("r").unwrap(),
            vec![with_exchanges(episode(0, 3), &[exchange(0)])]
        );
    }

    #[test]
    fn random_bytes_are_refused_untouched() {
        let (_dir, path) = tmp();
        // Deterministic pseudo-random bytes (xorshift), 8 KiB.
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        let bytes: Vec<u8> = (0..8192)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x as u8
            })
            .collect();
        std::fs::write(&path, &bytes).unwrap();
        let err = Store::open(&path).unwrap_err();
        assert!(matches!(err, StoreError::NotSqlite { .. }), "{err}");
        assert!(err.to_string().contains(&path.display().to_string()));
        assert_eq!(std::fs::read(&path).unwrap(), bytes);
        // The SQLite magic followed by garbage: still refused, still untouched.
        let mut fake = b"SQLite format 3\0".to_vec();
        fake.extend_from_slice(&bytes[..4096]);
        std::fs::write(&path, &fake).unwrap();
        let err = Store::open(&path).unwrap_err();
        assert!(
            matches!(
                err,
                StoreError::NotSqlite { .. } | StoreError::Open { .. } | StoreError::Foreign { .. }
            ),
            "{err}"
        );
        assert_eq!(std::fs::read(&path).unwrap(), fake);
        // A short text file.
        std::fs::write(&path, b"hello").unwrap();
        assert!(matches!(
            Store::open(&path),
            Err(StoreError::NotSqlite { .. })
        ));
        assert_eq!(std::fs::read(&path).unwrap(), b"hello");
    }

    #[test]
    fn foreign_sqlite_databases_are_refused_untouched() {
        let (dir, path) = tmp();
        {
            let c = Connection::open(&path).unwrap();
            c.execute_batch(
                "CREATE TABLE notes(id INTEGER PRIMARY KEY, body TEXT);
                             INSERT INTO notes(body) VALUES ('keep me');",
            )
            .unwrap();
        }
        let before = std::fs::read(&path).unwrap();
        let err = Store::open(&path).unwrap_err();
        assert!(
            matches!(
                err,
                StoreError::Foreign {
                    application_id: 0,
                    tables: 1,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().ends_with(&path.display().to_string()));
        assert_eq!(std::fs::read(&path).unwrap(), before);
        // Another application's id, even without tables.
        let other = dir.path().join("other.sqlite");
        {
            let c = Connection::open(&other).unwrap();
            c.pragma_update(None, "application_id", 0x1234_5678)
                .unwrap();
        }
        let before = std::fs::read(&other).unwrap();
        assert!(matches!(
            Store::open(&other),
            Err(StoreError::Foreign {
                application_id: 0x1234_5678,
                ..
            })
        ));
        assert_eq!(std::fs::read(&other).unwrap(), before);
        // A foreign database in WAL mode (read-only inspection must not checkpoint it).
        let wal = dir.path().join("wal.sqlite");
        {
            let c = Connection::open(&wal).unwrap();
            let _: String = c
                .pragma_update_and_check(None, "journal_mode", "WAL", |r| r.get(0))
                .unwrap();
            c.execute_batch("CREATE TABLE t(x); INSERT INTO t VALUES (1);")
                .unwrap();
        }
        let before = std::fs::read(&wal).unwrap();
        assert!(matches!(
            Store::open(&wal),
            Err(StoreError::Foreign { tables: 1, .. })
        ));
        assert_eq!(std::fs::read(&wal).unwrap(), before);
        // An empty file is adopted.
        let empty = dir.path().join("empty.sqlite");
        std::fs::write(&empty, b"").unwrap();
        Store::open(&empty).unwrap();
    }

    #[test]
    fn newer_schema_is_refused_untouched() {
        let (_dir, path) = tmp();
        {
            let mut store = Store::open(&path).unwrap();
            store.create_run(&run_row("r")).unwrap();
        }
        {
            let c = Connection::open(&path).unwrap();
            c.pragma_update(None, "user_version", SCHEMA_VERSION + 1)
                .unwrap();
        }
        let before = std::fs::read(&path).unwrap();
        let err = Store::open(&path).unwrap_err();
        assert!(
            matches!(err, StoreError::NewerSchema { found, supported, .. }
                if found == SCHEMA_VERSION + 1 && supported == SCHEMA_VERSION),
            "{err}"
        );
        assert_eq!(std::fs::read(&path).unwrap(), before);
    }

    #[test]
    fn read_only_directory() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let ro = dir.path().join("ro");
        std::fs::create_dir(&ro).unwrap();
        std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o555)).unwrap();
        // Root ignores directory permissions: find out by trying.
        let writable = std::fs::write(ro.join("probe"), b"x").is_ok();
        let path = ro.join("results.sqlite");
        let result = Store::open(&path);
        if writable {
            // Running as root: the directory is writable after all, so the store must open.
            let mut store = result.unwrap();
            store.create_run(&run_row("r")).unwrap();
        } else {
            let err = result.unwrap_err();
            assert!(matches!(err, StoreError::Open { .. }), "{err}");
            assert!(
                err.to_string().contains(&path.display().to_string()),
                "{err}"
            );
            assert!(!path.exists());
        }
        std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o755)).unwrap();
        // A missing directory fails the same way, for everyone.
        let missing = dir.path().join("no/such/dir/results.sqlite");
        let err = Store::open(&missing).unwrap_err();
        assert!(matches!(err, StoreError::Open { .. }), "{err}");
        assert!(
            err.to_string().ends_with(&missing.display().to_string()),
            "{err}"
        );
    }

    #[test]
    fn time_to_record_a_ten_subtask_episode() {
        let (_dir, path) = tmp();
        let mut store = Store::open(&path).unwrap();
        store.create_run(&run_row("r")).unwrap();
        let mut ep = episode(0, 10);
        for s in &mut ep.subtasks {
            s.trajectory = (0..60)
                .map(|i| [i as f32 * 0.5, 0.0, -(i as f32)])
                .collect();
            s.decisions = (0..60)
                .map(|i| DecisionRow {
                    step: i,
                    attempt: 1,
                    choice: format!("frontier {i}"),
                    confidence: Some(55.0),
                    verdict: None,
                    reason: "the hallway leads on".into(),
                    potentials: vec![(i, 2.0), (i + 1, 3.5)],
                })
                .collect();
        }
        let exchanges: Vec<Exchange> = (0..120).map(exchange).collect();
        let mut times = Vec::new();
        for i in 0..5 {
            ep.index = i;
            for s in &mut ep.subtasks {
                s.episode_index = i;
            }
            let t0 = Instant::now();
            store.record_episode("r", &ep, &exchanges).unwrap();
            times.push(t0.elapsed());
        }
        // Reported, not asserted (no wall-clock assertions in tests).
        println!(
            "record_episode (10 subtasks, 600 decisions, 120 exchanges): {:?} per episode \
             (5 runs: {times:?})",
            times.iter().sum::<Duration>() / 5
        );
        assert_eq!(store.finished_episodes("r").unwrap().len(), 5);
    }

    fn opt<T: std::fmt::Debug + Clone>(
        s: impl Strategy<Value = T>,
    ) -> impl Strategy<Value = Option<T>> {
        proptest::option::of(s)
    }

    fn decision() -> impl Strategy<Value = DecisionRow> {
        (
            any::<u32>(),
            1u32..6,
            ".{0,12}",
            opt(0.0f32..=100.0),
            opt("(confirm|reject|unclear)"),
            ".{0,20}",
        )
            .prop_map(
                |(step, attempt, choice, confidence, verdict, reason)| DecisionRow {
                    step,
                    attempt,
                    choice,
                    confidence,
                    verdict,
                    reason,
                    potentials: vec![(step % 7, 2.5), (3, f32::MIN_POSITIVE)],
                },
            )
    }

    fn subtask_strategy() -> impl Strategy<Value = SubtaskRecord> {
        let ends = prop_oneof![
            Just(SubtaskEnd::Reached),
            Just(SubtaskEnd::Answered),
            Just(SubtaskEnd::Budget),
            Just(SubtaskEnd::AttemptsExhausted),
            Just(SubtaskEnd::NoOptions),
            Just(SubtaskEnd::Unreachable),
        ];
        let goals = prop_oneof![
            Just(GoalKindTag::Object),
            Just(GoalKindTag::Description),
            Just(GoalKindTag::Image),
            Just(GoalKindTag::Question),
        ];
        let head = (
            goals,
            ".{0,30}",
            opt(any::<bool>()),
            opt(0.0f64..=1.0),
            opt(-1.0e6f32..1.0e6),
            opt(-1.0e6f32..1.0e6),
            -1.0e6f32..1.0e6,
            any::<u32>(),
            any::<u32>(),
            ends,
        );
        let tail = (
            opt(any::<u32>()),
            opt(any::<bool>()),
            opt(0.0f32..=100.0),
            any::<bool>(),
            opt(".{0,20}"),
            opt(".{0,20}"),
            proptest::collection::vec(proptest::array::uniform3(-1.0e4f32..1.0e4), 0..6),
            proptest::collection::vec(decision(), 0..5),
            (
                proptest::collection::btree_map("[a-z-]{1,12}", 0u32..1000, 0..4),
                any::<u64>(),
                any::<u64>(),
                0.0f64..1.0e3,
                0.0f64..1.0e5,
                0.0f64..1.0e5,
            ),
        );
        (head, tail).prop_map(
            |(
                (
                    goal_type,
                    goal,
                    success,
                    spl,
                    d_gt_m,
                    final_distance_m,
                    path_m,
                    steps,
                    budget,
                    end,
                ),
                (chosen, correct, conf, forced, answer, reference, trajectory, decisions, vlm),
            )| {
                let (calls, prompt_tokens, completion_tokens, cost_usd, latency_s, critical_s) =
                    vlm;
                SubtaskRecord {
                    episode_index: 0,
                    episode_id: String::new(),
                    scene: String::new(),
                    subtask: 0,
                    goal_type,
                    goal,
                    success,
                    spl,
                    d_gt_m,
                    final_distance_m,
                    path_m,
                    steps,
                    budget,
                    end,
                    chosen_instance: chosen,
                    chosen_correct: correct,
                    final_confidence: conf,
                    forced,
                    answer,
                    reference_answer: reference,
                    trajectory,
                    decisions,
                    vlm: VlmUsage {
                        failed: calls.iter().map(|(k, v)| (k.clone(), v / 2)).collect(),
                        calls,
                        prompt_tokens,
                        completion_tokens,
                        cost_usd,
                        latency_s,
                        critical_s,
                    },
                    agent_map_png: (steps % 3 == 0).then(|| vec![0x89, b'P', 0, 255]),
                }
            },
        )
    }

    fn episode_strategy() -> impl Strategy<Value = EpisodeRecord> {
        (
            any::<u32>(),
            ".{0,16}",
            "[a-z0-9-]{1,16}",
            any::<bool>(),
            opt(".{0,40}"),
            proptest::collection::vec(subtask_strategy(), 0..6),
            any::<u32>(),
            0.0f64..1.0e6,
            0usize..(1 << 40),
        )
            .prop_map(
                |(index, id, scene, aeqa, failed, subs, steps, wall_s, map_bytes)| {
                    let subtasks = subs
                        .into_iter()
                        .enumerate()
                        .map(|(i, mut s)| {
                            s.episode_index = index;
                            s.episode_id = id.clone();
                            s.scene = scene.clone();
                            s.subtask = i * 3; // gaps are fine
                            s
                        })
                        .collect();
                    EpisodeRecord {
                        index,
                        id,
                        scene,
                        benchmark: if aeqa {
                            Benchmark::Aeqa
                        } else {
                            Benchmark::Goat
                        },
                        status: failed.map_or(EpisodeStatus::Finished, EpisodeStatus::Failed),
                        subtasks,
                        steps,
                        wall_s,
                        map_bytes,
                        exchanges: Vec::new(),
                    }
                },
            )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(16))]
        #[test]
        fn episodes_round_trip(eps in proptest::collection::vec(episode_strategy(), 1..4)) {
            let (_dir, path) = tmp();
            let mut store = Store::open(&path).unwrap();
            store.create_run(&run_row("p")).unwrap();
            let mut expected: Vec<EpisodeRecord> = Vec::new();
            for ep in eps {
                if expected.iter().any(|e| e.index == ep.index) {
                    continue;
                }
                store.record_episode("p", &ep, &[]).unwrap();
                expected.push(ep);
            }
            expected.sort_by_key(|e| e.index);
            prop_assert_eq!(store.episodes("p").unwrap(), expected);
        }
    }
}
