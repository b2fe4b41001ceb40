//! Reading episodes back: the recorded episode indices, the episodes with their subtasks and
//! decisions, and their VLM exchanges.

use super::codec::{enum_col, json_col, u32_col};
use super::{Exchange, Store, StoreError, sq};
use rusqlite::params;
use scope_runtime::record::{
    DecisionRow, EpisodeRecord, EpisodeStatus, SubtaskEnd, SubtaskRecord, VlmUsage,
};
use scope_runtime::spec::GoalKindTag;
use std::collections::BTreeSet;

impl Store {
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
                views: Vec::new(),
                images: Vec::new(),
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
            ep.views = self.step_views(run_id, ep.index)?;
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
                        response_text, image_hashes_json, subtask, step, call, prompt_text,
                        request_hash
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
                subtask: u32_col(path, "vlm_exchanges.subtask", r.get(8).map_err(&e)?)?,
                step: u32_col(path, "vlm_exchanges.step", r.get(9).map_err(&e)?)?,
                call: r.get(10).map_err(&e)?,
                prompt_text: r.get(11).map_err(&e)?,
                request_hash: r.get(12).map_err(&e)?,
            });
        }
        Ok(out)
    }
}
