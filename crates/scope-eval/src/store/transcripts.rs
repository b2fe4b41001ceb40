//! Transcripts beyond the exchange rows: each step's view (`step_views`) and the images that
//! exchanges and step views name (`vlm_images`), stored once per run under the SHA-256 of the
//! encoded file — a snapshot shown in forty prompts costs its bytes once.

use super::codec::{json_col, to_json, u32_col};
use super::{Store, StoreError, sq};
use rusqlite::{OptionalExtension, Transaction, params};
use scope_runtime::record::{EpisodeRecord, StepView};
use std::path::Path;

/// One stored image: the encoded file as the backend received it (or the view or map the
/// driver stored).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StoredImage {
    /// MIME type (`image/jpeg`, `image/png`).
    pub mime: String,
    /// The file.
    pub data: Vec<u8>,
}

/// What a run's transcripts cost in the store.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TranscriptSize {
    /// Exchanges recorded.
    pub exchanges: u64,
    /// Bytes of prompt and response text.
    pub text_bytes: u64,
    /// Distinct images stored.
    pub images: u64,
    /// Bytes of stored images.
    pub image_bytes: u64,
}

/// Writes `ep`'s step views and its images inside `tx` (an image the run already has is kept
/// as it is: same hash, same file).
pub(super) fn write_views(
    tx: &Transaction<'_>,
    path: &Path,
    run_id: &str,
    ep: &EpisodeRecord,
) -> Result<(), StoreError> {
    let e = sq(path);
    let mut views = tx
        .prepare_cached(
            "INSERT INTO step_views(run_id, episode_index, step, subtask, position_json, yaw_rad,
                                    view_hash, map_hash)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
        )
        .map_err(&e)?;
    for v in &ep.views {
        views
            .execute(params![
                run_id,
                ep.index,
                v.step,
                v.subtask,
                to_json(path, "step_views.position_json", &v.position)?,
                f64::from(v.yaw_rad),
                v.view,
                v.map,
            ])
            .map_err(&e)?;
    }
    let mut images = tx
        .prepare_cached(
            "INSERT OR IGNORE INTO vlm_images(run_id, hash, mime, data) VALUES (?1, ?2, ?3, ?4)",
        )
        .map_err(&e)?;
    for img in &ep.images {
        images
            .execute(params![run_id, img.hash(), img.mime, &img.data[..]])
            .map_err(&e)?;
    }
    Ok(())
}

impl Store {
    /// Stores images of run `run_id` ahead of the episodes that name them (a cluster worker
    /// sends them while its episode runs), in one transaction; an image the run has already is
    /// kept as it is. Returns how many were new.
    ///
    /// # Errors
    /// [`StoreError::UnknownRun`] (nothing is written), [`StoreError::Sqlite`].
    pub fn put_images(
        &mut self,
        run_id: &str,
        images: &[std::sync::Arc<scope_vlm::encode::EncodedImage>],
    ) -> Result<usize, StoreError> {
        let path = self.path.clone();
        let e = sq(&path);
        let tx = self
            .conn
            .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)
            .map_err(&e)?;
        super::write::require_run(&tx, &path, run_id)?;
        let mut new = 0;
        {
            let mut put = tx
                .prepare_cached(
                    "INSERT OR IGNORE INTO vlm_images(run_id, hash, mime, data)
                     VALUES (?1, ?2, ?3, ?4)",
                )
                .map_err(&e)?;
            for img in images {
                new += put
                    .execute(params![run_id, img.hash(), img.mime, &img.data[..]])
                    .map_err(&e)?;
            }
        }
        tx.commit().map_err(&e)?;
        Ok(new)
    }

    /// Which of `hashes` run `run_id` has no image for (in the order given, each once).
    ///
    /// # Errors
    /// [`StoreError::Sqlite`].
    pub fn missing_images<'h>(
        &self,
        run_id: &str,
        hashes: impl IntoIterator<Item = &'h str>,
    ) -> Result<Vec<String>, StoreError> {
        let e = sq(&self.path);
        let mut has = self
            .conn
            .prepare_cached("SELECT 1 FROM vlm_images WHERE run_id = ?1 AND hash = ?2")
            .map_err(&e)?;
        let mut seen = std::collections::BTreeSet::new();
        let mut out = Vec::new();
        for h in hashes {
            if !seen.insert(h) {
                continue;
            }
            let found: Option<i64> = has
                .query_row(params![run_id, h], |r| r.get(0))
                .optional()
                .map_err(&e)?;
            if found.is_none() {
                out.push(h.to_owned());
            }
        }
        Ok(out)
    }

    /// The step views recorded with an episode, by step (empty for an unknown episode or one
    /// recorded before step views were kept).
    ///
    /// # Errors
    /// [`StoreError::Sqlite`], [`StoreError::Decode`].
    pub fn step_views(
        &self,
        run_id: &str,
        episode_index: u32,
    ) -> Result<Vec<StepView>, StoreError> {
        let path = &self.path;
        let e = sq(path);
        let mut st = self
            .conn
            .prepare_cached(
                "SELECT step, subtask, position_json, yaw_rad, view_hash, map_hash
                 FROM step_views WHERE run_id = ?1 AND episode_index = ?2 ORDER BY step",
            )
            .map_err(&e)?;
        let mut rows = st.query(params![run_id, episode_index]).map_err(&e)?;
        let mut out = Vec::new();
        while let Some(r) = rows.next().map_err(&e)? {
            let position: String = r.get(2).map_err(&e)?;
            let yaw: f64 = r.get(3).map_err(&e)?;
            out.push(StepView {
                step: u32_col(path, "step_views.step", r.get(0).map_err(&e)?)?,
                subtask: u32_col(path, "step_views.subtask", r.get(1).map_err(&e)?)?,
                position: json_col(path, "step_views.position_json", &position)?,
                yaw_rad: yaw as f32,
                view: r.get(4).map_err(&e)?,
                map: r.get(5).map_err(&e)?,
            });
        }
        Ok(out)
    }

    /// The image a run stored under `hash` (64 hex digits), if it did.
    ///
    /// # Errors
    /// [`StoreError::Sqlite`].
    pub fn image(&self, run_id: &str, hash: &str) -> Result<Option<StoredImage>, StoreError> {
        self.conn
            .prepare_cached("SELECT mime, data FROM vlm_images WHERE run_id = ?1 AND hash = ?2")
            .and_then(|mut st| {
                st.query_row(params![run_id, hash], |r| {
                    Ok(StoredImage {
                        mime: r.get(0)?,
                        data: r.get(1)?,
                    })
                })
                .optional()
            })
            .map_err(sq(&self.path))
    }

    /// What `run_id`'s transcripts cost: exchanges, their text bytes, distinct images and their
    /// bytes.
    ///
    /// # Errors
    /// [`StoreError::Sqlite`].
    pub fn transcript_size(&self, run_id: &str) -> Result<TranscriptSize, StoreError> {
        let e = sq(&self.path);
        let (exchanges, text_bytes): (i64, i64) = self
            .conn
            .query_row(
                "SELECT count(*), coalesce(sum(length(CAST(prompt_text AS BLOB))
                                              + length(CAST(response_text AS BLOB))), 0)
                 FROM vlm_exchanges WHERE run_id = ?1",
                params![run_id],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .map_err(&e)?;
        let (images, image_bytes): (i64, i64) = self
            .conn
            .query_row(
                "SELECT count(*), coalesce(sum(length(data)), 0) FROM vlm_images
                 WHERE run_id = ?1",
                params![run_id],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .map_err(&e)?;
        Ok(TranscriptSize {
            exchanges: exchanges.cast_unsigned(),
            text_bytes: text_bytes.cast_unsigned(),
            images: images.cast_unsigned(),
            image_bytes: image_bytes.cast_unsigned(),
        })
    }
}
