//! The result store: one SQLite file (WAL mode, `synchronous = NORMAL`) holding runs, their
//! episodes, subtasks, decisions, VLM exchanges (transcripts: prompt text with image
//! placeholders, response, image hashes), each step's view, and the images those name — once
//! per run, keyed by the SHA-256 of the encoded file (`vlm_images`).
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

mod codec;
mod error;
#[cfg(test)]
mod proptests;
mod read;
mod rows;
mod runs;
#[cfg(test)]
mod tests;
mod transcripts;
mod write;

pub(crate) use codec::enum_name;
pub use error::StoreError;
pub use rows::{RunRow, RunStatus, config_hash};
pub use transcripts::{StoredImage, TranscriptSize};

use error::sq;
use rusqlite::{Connection, ErrorCode, OpenFlags, params};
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
    plan            TEXT NOT NULL DEFAULT '{}',
    status_reason   TEXT NOT NULL DEFAULT ''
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
    subtask           INTEGER NOT NULL DEFAULT 0,
    step              INTEGER NOT NULL DEFAULT 0,
    call              TEXT NOT NULL DEFAULT '',
    prompt_text       TEXT NOT NULL DEFAULT '',
    request_hash      TEXT NOT NULL DEFAULT '',
    PRIMARY KEY (run_id, episode_index, seq),
    FOREIGN KEY (run_id, episode_index) REFERENCES episodes(run_id, episode_index)
        ON DELETE CASCADE
);
CREATE TABLE IF NOT EXISTS step_views (
    run_id        TEXT NOT NULL,
    episode_index INTEGER NOT NULL,
    step          INTEGER NOT NULL,
    subtask       INTEGER NOT NULL,
    position_json TEXT NOT NULL,
    yaw_rad       REAL NOT NULL,
    view_hash     TEXT,
    map_hash      TEXT,
    PRIMARY KEY (run_id, episode_index, step),
    FOREIGN KEY (run_id, episode_index) REFERENCES episodes(run_id, episode_index)
        ON DELETE CASCADE
);
CREATE TABLE IF NOT EXISTS vlm_images (
    run_id TEXT NOT NULL REFERENCES runs(run_id) ON DELETE CASCADE,
    hash   TEXT NOT NULL,
    mime   TEXT NOT NULL,
    data   BLOB NOT NULL,
    PRIMARY KEY (run_id, hash)
);
CREATE TABLE IF NOT EXISTS run_metrics (
    run_id       TEXT PRIMARY KEY REFERENCES runs(run_id) ON DELETE CASCADE,
    metrics_json TEXT NOT NULL
);
";

/// One VLM exchange of an episode, as the driver recorded it (the rows of `vlm_exchanges`).
pub use scope_runtime::record::ExchangeRecord as Exchange;

/// An open result store.
#[derive(Debug)]
pub struct Store {
    conn: Connection,
    path: PathBuf,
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
        let has_column = |table: &str, column: &str| -> Result<bool, StoreError> {
            let n: i64 = tx
                .query_row(
                    "SELECT count(*) FROM pragma_table_info(?1) WHERE name = ?2",
                    [table, column],
                    |r| r.get(0),
                )
                .map_err(sq(&path))?;
            Ok(n > 0)
        };
        let has_potentials = has_column("decisions", "potentials_json")?;
        let has_maps = has_column("subtasks", "agent_map_png")?;
        let has_reason = has_column("runs", "status_reason")?;
        // Stores made before transcripts: exchanges without prompt text, step or call (old
        // rows read back with empty ones).
        for (column, ty) in [
            ("subtask", "INTEGER NOT NULL DEFAULT 0"),
            ("step", "INTEGER NOT NULL DEFAULT 0"),
            ("call", "TEXT NOT NULL DEFAULT ''"),
            ("prompt_text", "TEXT NOT NULL DEFAULT ''"),
            ("request_hash", "TEXT NOT NULL DEFAULT ''"),
        ] {
            if !has_column("vlm_exchanges", column)? {
                tx.execute_batch(&format!(
                    "ALTER TABLE vlm_exchanges ADD COLUMN {column} {ty}"
                ))
                .map_err(sq(&path))?;
            }
        }
        if !has_reason {
            tx.execute_batch("ALTER TABLE runs ADD COLUMN status_reason TEXT NOT NULL DEFAULT ''")
                .map_err(sq(&path))?;
        }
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
