//! What crosses the cluster: a [`WorkItem`] per planned episode (JSON, on the work stream), a
//! [`ResultHeader`] per finished delivery (JSON, on the results stream) and the episode's record
//! with its transcript images as one object-store entry ([`encode_payload`], a framed binary
//! layout: images are most of a result and would grow by a third as base64).

use scope_eval::store::config_hash;
use scope_runtime::record::EpisodeRecord;
use scope_runtime::spec::Benchmark;
use scope_vlm::encode::EncodedImage;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::Arc;

/// Errors decoding what came over the cluster.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    /// A JSON message that is not what its subject carries.
    #[error("a {what} message cannot be read: {message}")]
    Json {
        /// What was expected (`work item`, `result header`, `worker heartbeat`).
        what: &'static str,
        /// The JSON error.
        message: String,
    },
    /// A result payload that is cut short or malformed.
    #[error("an episode result payload is malformed at byte {at}: {message}")]
    Payload {
        /// Byte offset of the problem.
        at: usize,
        /// What is wrong.
        message: String,
    },
    /// A work item whose configuration does not hash to the hash it carries.
    #[error(
        "work item {run}/{index}: its configuration hashes to {actual}, not to the {claimed} it \
         carries; refused"
    )]
    ConfigHash {
        /// The run.
        run: String,
        /// The episode.
        index: u32,
        /// The hash in the item.
        claimed: String,
        /// The hash of the configuration text in the item.
        actual: String,
    },
}

/// Where a run's episodes come from; a worker rebuilds the episode from this, its seed and its
/// configuration (generation and loading are deterministic).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ItemSource {
    /// `episodes` generated houses (episode `i` is the `i`-th of [`scope_runtime::spec::generated`]).
    Generated {
        /// Episodes of the run.
        episodes: u32,
    },
    /// A dataset: a relative path below the worker's datasets directory (the coordinator's
    /// `daemon.datasets_dir` on the coordinator's machine, `scope worker --datasets` on the
    /// worker's).
    Dataset {
        /// The relative path, as the submission named it.
        path: PathBuf,
    },
}

/// One planned episode of a run: everything a worker needs to run it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorkItem {
    /// The run.
    pub run_id: String,
    /// The episode's index in the run.
    pub index: u32,
    /// The episode's id (`gen-3/ep-0`): a failure recorded without running it names it.
    pub episode_id: String,
    /// Its scene.
    pub scene: String,
    /// The benchmark.
    pub benchmark: Benchmark,
    /// The run seed.
    pub seed: u64,
    /// Where the episode comes from.
    pub source: ItemSource,
    /// The run's resolved configuration (TOML), as the store keeps it.
    pub config_toml: String,
    /// SHA-256 of `config_toml`, lower-case hex: the store's `runs.config_hash`.
    pub config_hash: String,
}

impl WorkItem {
    /// The item's JSON.
    pub fn to_json(&self) -> Vec<u8> {
        // A struct of strings and numbers always serialises.
        serde_json::to_vec(self).unwrap_or_default()
    }

    /// Reads an item.
    ///
    /// # Errors
    /// [`WireError::Json`].
    pub fn from_json(bytes: &[u8]) -> Result<Self, WireError> {
        serde_json::from_slice(bytes).map_err(|e| WireError::Json {
            what: "work item",
            message: e.to_string(),
        })
    }

    /// Checks that the configuration hashes to the hash the item carries.
    ///
    /// # Errors
    /// [`WireError::ConfigHash`] naming both hashes.
    pub fn verify(&self) -> Result<(), WireError> {
        let actual = config_hash(&self.config_toml);
        if actual == self.config_hash {
            Ok(())
        } else {
            Err(WireError::ConfigHash {
                run: self.run_id.clone(),
                index: self.index,
                claimed: self.config_hash.clone(),
                actual,
            })
        }
    }

    /// The message id JetStream de-duplicates publishes by (`run:index:hash`).
    pub fn msg_id(&self) -> String {
        format!("{}:{}:{}", self.run_id, self.index, self.config_hash)
    }
}

/// What a worker publishes when a delivery of an item ends: which episode, under which
/// configuration, and where its record is.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResultHeader {
    /// The run.
    pub run_id: String,
    /// The episode.
    pub index: u32,
    /// The configuration hash of the item it ran (a result for another configuration of the
    /// run is stale and dropped).
    pub config_hash: String,
    /// The worker that ran it.
    pub worker: String,
    /// Which delivery of the item this was (1 = first).
    pub delivery: u32,
    /// The object-store entry holding the record and its images ([`encode_payload`]).
    pub object: String,
    /// Set when the episode's VLM calls failed beyond what `[eval]` allows: the run fails.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vlm_failure: Option<String>,
}

impl ResultHeader {
    /// The header's JSON.
    pub fn to_json(&self) -> Vec<u8> {
        serde_json::to_vec(self).unwrap_or_default()
    }

    /// Reads a header.
    ///
    /// # Errors
    /// [`WireError::Json`].
    pub fn from_json(bytes: &[u8]) -> Result<Self, WireError> {
        serde_json::from_slice(bytes).map_err(|e| WireError::Json {
            what: "result header",
            message: e.to_string(),
        })
    }
}

/// A worker's announcement, published every `cluster.heartbeat_s`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorkerBeat {
    /// The worker's id (`host-pid` unless given).
    pub worker: String,
    /// Its host name.
    pub host: String,
    /// Episodes it runs at once at most (`--parallel`).
    pub parallel: u32,
    /// Episodes running now.
    pub running: u32,
    /// Deliveries it has finished (results published) since it started.
    pub finished: u64,
    /// Deliveries it refused or gave up (unverifiable configuration, spent deliveries).
    pub refused: u64,
    /// Seconds since it started.
    pub uptime_s: f64,
    /// The VLM endpoints it has used, with the share of their limits it applies.
    #[serde(default)]
    pub endpoints: Vec<crate::shares::EndpointUse>,
}

impl WorkerBeat {
    /// The heartbeat's JSON.
    pub fn to_json(&self) -> Vec<u8> {
        serde_json::to_vec(self).unwrap_or_default()
    }

    /// Reads a heartbeat.
    ///
    /// # Errors
    /// [`WireError::Json`].
    pub fn from_json(bytes: &[u8]) -> Result<Self, WireError> {
        serde_json::from_slice(bytes).map_err(|e| WireError::Json {
            what: "worker heartbeat",
            message: e.to_string(),
        })
    }
}

const MAGIC: &[u8; 4] = b"SCR1";

/// The record (JSON, its `images` travel beside it) and its transcript images as one buffer:
/// `SCR1`, u32 JSON length, JSON, u32 image count, then per image u16 MIME length, MIME, u32
/// length, bytes (little-endian lengths).
pub fn encode_payload(record: &EpisodeRecord) -> Vec<u8> {
    let json = serde_json::to_vec(record).unwrap_or_default();
    let images: usize = record
        .images
        .iter()
        .map(|i| i.len() + i.mime.len() + 6)
        .sum();
    let mut out = Vec::with_capacity(12 + json.len() + images);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(&json);
    out.extend_from_slice(&(record.images.len() as u32).to_le_bytes());
    for img in &record.images {
        out.extend_from_slice(&(img.mime.len() as u16).to_le_bytes());
        out.extend_from_slice(img.mime.as_bytes());
        out.extend_from_slice(&(img.data.len() as u32).to_le_bytes());
        out.extend_from_slice(&img.data);
    }
    out
}

/// Reads a buffer [`encode_payload`] wrote; each image's hash is computed from its bytes.
///
/// # Errors
/// [`WireError::Payload`] naming the byte where it is cut short or malformed.
pub fn decode_payload(bytes: &[u8]) -> Result<EpisodeRecord, WireError> {
    let mut r = Reader { bytes, at: 0 };
    if r.take(4)? != MAGIC {
        return Err(WireError::Payload {
            at: 0,
            message: "it does not start with SCR1".into(),
        });
    }
    let n = r.u32()? as usize;
    let at = r.at;
    let json = r.take(n)?;
    let mut record: EpisodeRecord =
        serde_json::from_slice(json).map_err(|e| WireError::Payload {
            at,
            message: format!("the record cannot be read: {e}"),
        })?;
    let count = r.u32()? as usize;
    let mut images = Vec::with_capacity(count.min(1 << 16));
    for _ in 0..count {
        let m = r.u16()? as usize;
        let at = r.at;
        let mime = std::str::from_utf8(r.take(m)?).map_err(|_| WireError::Payload {
            at,
            message: "an image's MIME type is not UTF-8".into(),
        })?;
        let mime: &'static str = match mime {
            "image/jpeg" => "image/jpeg",
            "image/png" => "image/png",
            other => {
                return Err(WireError::Payload {
                    at,
                    message: format!("unknown image type `{other}`"),
                });
            }
        };
        let len = r.u32()? as usize;
        let data = r.take(len)?.to_vec();
        images.push(Arc::new(EncodedImage::from_file(mime, data)));
    }
    if r.at != bytes.len() {
        return Err(WireError::Payload {
            at: r.at,
            message: format!("{} bytes follow the last image", bytes.len() - r.at),
        });
    }
    record.images = images;
    Ok(record)
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], WireError> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len());
        let Some(end) = end else {
            return Err(WireError::Payload {
                at: self.at,
                message: format!(
                    "{n} bytes are announced, {} are left",
                    self.bytes.len() - self.at
                ),
            });
        };
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }

    fn u32(&mut self) -> Result<u32, WireError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u16(&mut self) -> Result<u16, WireError> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use scope_runtime::record::EpisodeStatus;

    fn record(images: Vec<(bool, Vec<u8>)>) -> EpisodeRecord {
        EpisodeRecord {
            index: 3,
            id: "gen-3/ep-0".into(),
            scene: "gen-3".into(),
            benchmark: Benchmark::Goat,
            status: EpisodeStatus::Failed("a reason".into()),
            subtasks: Vec::new(),
            steps: 7,
            wall_s: 1.5,
            map_bytes: 10,
            exchanges: Vec::new(),
            views: Vec::new(),
            images: images
                .into_iter()
                .map(|(png, d)| {
                    Arc::new(EncodedImage::from_file(
                        if png { "image/png" } else { "image/jpeg" },
                        d,
                    ))
                })
                .collect(),
        }
    }

    #[test]
    fn an_item_verifies_only_against_its_own_configuration() {
        let toml = "[vlm]\nbackend = \"surrogate\"\n".to_owned();
        let mut item = WorkItem {
            run_id: "r1".into(),
            index: 2,
            episode_id: "gen-2/ep-0".into(),
            scene: "gen-2".into(),
            benchmark: Benchmark::Goat,
            seed: 0,
            source: ItemSource::Generated { episodes: 4 },
            config_hash: config_hash(&toml),
            config_toml: toml,
        };
        assert!(item.verify().is_ok());
        assert_eq!(WorkItem::from_json(&item.to_json()).unwrap(), item);
        item.config_toml.push_str("[x]\n");
        let e = item.verify().unwrap_err().to_string();
        assert!(e.contains("r1/2") && e.contains("refused"), "{e}");
        assert!(WorkItem::from_json(b"{").is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// Any record with any images comes back as it went, images and hashes included; any
        /// truncation of it is an error, never a panic.
        #[test]
        fn payload_round_trips_and_truncations_fail(
            images in prop::collection::vec((any::<bool>(), prop::collection::vec(any::<u8>(), 0..300)), 0..6),
            cut in any::<prop::sample::Index>(),
        ) {
            let rec = record(images);
            let bytes = encode_payload(&rec);
            let back = decode_payload(&bytes).unwrap();
            prop_assert_eq!(&back.id, &rec.id);
            prop_assert_eq!(&back.status, &rec.status);
            prop_assert_eq!(back.images.len(), rec.images.len());
            for (a, b) in back.images.iter().zip(&rec.images) {
                prop_assert_eq!(a.hash(), b.hash());
                prop_assert_eq!(a.mime, b.mime);
            }
            let n = cut.index(bytes.len());
            prop_assert!(decode_payload(&bytes[..n]).is_err());
        }
    }
}
