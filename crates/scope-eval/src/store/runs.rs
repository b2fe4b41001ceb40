//! Runs: creating them, reading them back, their status and their metrics.

use super::codec::{enum_col, enum_name};
use super::{RunRow, RunStatus, Store, StoreError, sq};
use rusqlite::{OptionalExtension, params};

impl Store {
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

    /// Sets a run's status (and clears the reason a failed run carried).
    ///
    /// # Errors
    /// [`StoreError::UnknownRun`]; [`StoreError::Sqlite`].
    pub fn set_run_status(&mut self, run_id: &str, status: RunStatus) -> Result<(), StoreError> {
        self.set_status_with_reason(run_id, status, "")
    }

    /// Marks a run failed with the reason (what a report and a comparison show in place of its
    /// metrics: a failed run's numbers are not a result).
    ///
    /// # Errors
    /// [`StoreError::UnknownRun`]; [`StoreError::Sqlite`].
    pub fn set_run_failed(&mut self, run_id: &str, reason: &str) -> Result<(), StoreError> {
        self.set_status_with_reason(run_id, RunStatus::Failed, reason)
    }

    /// Why a failed run failed (`None` for a run that is not failed; an empty reason for a
    /// failed run stored without one).
    ///
    /// # Errors
    /// [`StoreError::UnknownRun`]; [`StoreError::Sqlite`].
    pub fn run_failure(&self, run_id: &str) -> Result<Option<String>, StoreError> {
        let row: Option<(String, String)> = self
            .conn
            .query_row(
                "SELECT status, status_reason FROM runs WHERE run_id = ?1",
                params![run_id],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()
            .map_err(sq(&self.path))?;
        match row {
            None => Err(StoreError::UnknownRun {
                run_id: run_id.to_owned(),
                path: self.path.clone(),
            }),
            Some((status, reason)) => Ok((status == RunStatus::Failed.as_str()).then_some(reason)),
        }
    }

    fn set_status_with_reason(
        &mut self,
        run_id: &str,
        status: RunStatus,
        reason: &str,
    ) -> Result<(), StoreError> {
        let n = self
            .conn
            .execute(
                "UPDATE runs SET status = ?2, status_reason = ?3 WHERE run_id = ?1",
                params![run_id, enum_name(&status), reason],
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
}
