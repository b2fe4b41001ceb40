//! Recording an episode: its row, its subtasks, their decisions, its VLM exchanges, its step
//! views and their images, in one transaction.

use super::codec::{enum_name, to_json};
use super::{Exchange, Store, StoreError, sq};
use rusqlite::{OptionalExtension, Transaction, params};
use scope_runtime::record::{EpisodeRecord, EpisodeStatus};
use std::collections::BTreeSet;
use std::path::Path;

impl Store {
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
}

/// [`StoreError::UnknownRun`] unless the store has run `run_id` (read inside `tx`).
pub(super) fn require_run(
    tx: &Transaction<'_>,
    path: &Path,
    run_id: &str,
) -> Result<(), StoreError> {
    let run: Option<i64> = tx
        .query_row(
            "SELECT 1 FROM runs WHERE run_id = ?1",
            params![run_id],
            |r| r.get(0),
        )
        .optional()
        .map_err(sq(path))?;
    match run {
        Some(_) => Ok(()),
        None => Err(StoreError::UnknownRun {
            run_id: run_id.to_owned(),
            path: path.to_owned(),
        }),
    }
}

/// Writes one episode inside `tx` (the caller commits).
pub(super) fn write_episode(
    tx: &Transaction<'_>,
    path: &Path,
    run_id: &str,
    ep: &EpisodeRecord,
    exchanges: &[Exchange],
) -> Result<(), StoreError> {
    let e = sq(path);
    require_run(tx, path, run_id)?;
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
                                       image_hashes_json, subtask, step, call, prompt_text,
                                       request_hash)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15)",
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
            x.subtask,
            x.step,
            x.call,
            x.prompt_text,
            x.request_hash,
        ])
        .map_err(&e)?;
    }
    super::transcripts::write_views(tx, path, run_id, ep)?;
    Ok(())
}
