//! What crosses the cluster: a [`WorkItem`] per planned episode (JSON, on the work stream), a
//! [`ResultHeader`] per finished delivery (JSON, on the results stream) and the episode's record
//! with its transcript images as one object-store entry ([`encode_payload`], a framed binary
//! layout: images are most of a result and would grow by a third as base64), and a running
//! episode's live map as a [`LiveFrame`] (core NATS, [`LiveFrame::encode`]: a small framed
//! payload, the view's fields as JSON and the PNG as it is; NATS headers would have to carry the
//! goal text, which may hold any character, as a header value).

use scope_eval::store::config_hash;
use scope_runtime::record::EpisodeRecord;
use scope_runtime::spec::{Benchmark, GeneratedOrigin};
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
    /// A live map message that is cut short, malformed, too large or on another subject than
    /// its header names.
    #[error("a live map message is malformed: {message}")]
    LiveMap {
        /// What is wrong.
        message: String,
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
        /// The episode's house and rank: a worker generates that house alone
        /// ([`scope_runtime::spec::generated_one`]); without it (an older coordinator), the
        /// run's houses.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        house: Option<GeneratedOrigin>,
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
    /// The W3C `traceparent` of the coordinator's span of the run, when it exports traces
    /// ([`crate::trace`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub traceparent: Option<String>,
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
        read_json("work item", bytes)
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
    /// The object-store entry holding the record and its images ([`encode_payload`]); `None`
    /// when they travel in the result message itself (whose header then carries this header
    /// as [`RESULT_HEADER`]): every record that fits in the server's message limit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object: Option<String>,
    /// Set when the episode's VLM calls failed beyond what `[eval]` allows: the run fails.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vlm_failure: Option<String>,
    /// The SHA-256 of each image the record names that went ahead to the images stream
    /// instead ([`crate::images`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ahead: Vec<String>,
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
        read_json("result header", bytes)
    }
}

/// The NATS header that carries a [`ResultHeader`] when the record is the message's payload.
pub const RESULT_HEADER: &str = "Scope-Result";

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
        read_json("worker heartbeat", bytes)
    }
}

/// `bytes` as the JSON of a `what`.
fn read_json<T: serde::de::DeserializeOwned>(
    what: &'static str,
    bytes: &[u8],
) -> Result<T, WireError> {
    serde_json::from_slice(bytes).map_err(|e| WireError::Json {
        what,
        message: e.to_string(),
    })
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
        let Some(mime) = known_mime(mime) else {
            return Err(WireError::Payload {
                at,
                message: format!("unknown image type `{mime}`"),
            });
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

/// The MIME types of transcript images, as the `'static` names [`EncodedImage`] keeps
/// (`None` for any other).
pub fn known_mime(mime: &str) -> Option<&'static str> {
    match mime {
        "image/jpeg" => Some("image/jpeg"),
        "image/png" => Some("image/png"),
        _ => None,
    }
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

/// The first bytes of a [`LiveFrame`].
const LIVE_MAGIC: &[u8; 4] = b"SCL1";
/// The longest header a [`LiveFrame`] may carry (bytes of JSON): a goal text and a few thousand
/// frontiers.
pub const MAX_LIVE_HEADER_BYTES: usize = 256 * 1024;
/// The largest PNG a [`LiveFrame`] may carry (bytes): a map of 1000 × 1000 cells at 2 px per
/// cell is well below it; the server's `max_payload` (1 MiB unless configured) usually binds
/// first.
pub const MAX_LIVE_PNG_BYTES: usize = 4 * 1024 * 1024;
/// The signature every PNG file starts with.
const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];

/// One frontier of a live map: stable id, centroid (habitat frame, metres) and value, as the
/// daemon's live view lists it ([`scope_runtime::live::LiveFrontier`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LiveMapFrontier {
    /// Stable id (the number drawn on the map).
    pub id: u32,
    /// Centroid `[x, y, z]` (habitat frame, metres).
    #[serde(deserialize_with = "f32x3_or_nan")]
    pub centroid: [f32; 3],
    /// The policy's value of the frontier after the step.
    #[serde(deserialize_with = "f32_or_nan")]
    pub value: f32,
}

/// What a live map shows beside its picture: the fields of the daemon's live view (its
/// `map_url` is the coordinator's to make) and the worker that ran the step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LiveHeader {
    /// The run.
    pub run: String,
    /// The episode's index in the run.
    pub episode: u32,
    /// The episode's global step the map is of.
    pub step: u32,
    /// Subtask index.
    pub subtask: u32,
    /// The goal text.
    pub goal: String,
    /// The agent's position `[x, y, z]` (habitat frame, metres).
    #[serde(deserialize_with = "f32x3_or_nan")]
    pub agent: [f32; 3],
    /// The frontiers with their values, in id order.
    pub frontiers: Vec<LiveMapFrontier>,
    /// The worker that sent it.
    pub worker: String,
}

impl LiveHeader {
    /// The header of `map`, an episode of `run` running on `worker`.
    pub fn of(run: &str, worker: &str, map: &scope_runtime::live::LiveMap) -> Self {
        Self {
            run: run.to_owned(),
            episode: map.episode,
            step: map.step,
            subtask: map.subtask,
            goal: map.goal.clone(),
            agent: [map.agent.x, map.agent.y, map.agent.z],
            frontiers: map
                .frontiers
                .iter()
                .map(|f| LiveMapFrontier {
                    id: f.id,
                    centroid: f.centroid,
                    value: f.value,
                })
                .collect(),
            worker: worker.to_owned(),
        }
    }
}

/// A running episode's live map as a worker publishes it on `P.live.<run>.<index>`: the header
/// and the map rendered as a PNG.
///
/// The payload ([`LiveFrame::encode`]) is `SCL1`, a little-endian u32 header length, the header
/// as JSON (at most [`MAX_LIVE_HEADER_BYTES`]), then the PNG to the end (at most
/// [`MAX_LIVE_PNG_BYTES`]). Numbers that are not finite travel as JSON `null` and come back as
/// NaN (which the daemon's JSON shows as `null` again, as for a local episode).
#[derive(Clone, PartialEq)]
pub struct LiveFrame {
    /// What the map shows beside its picture.
    pub header: LiveHeader,
    /// The map as a PNG.
    pub png: Vec<u8>,
}

impl std::fmt::Debug for LiveFrame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveFrame")
            .field("header", &self.header)
            .field("png_bytes", &self.png.len())
            .finish()
    }
}

impl LiveFrame {
    /// The frame's payload.
    pub fn encode(&self) -> Vec<u8> {
        // A struct of strings and numbers always serialises.
        let json = serde_json::to_vec(&self.header).unwrap_or_default();
        let mut out = Vec::with_capacity(8 + json.len() + self.png.len());
        out.extend_from_slice(LIVE_MAGIC);
        out.extend_from_slice(&(json.len() as u32).to_le_bytes());
        out.extend_from_slice(&json);
        out.extend_from_slice(&self.png);
        out
    }

    /// Reads a payload [`LiveFrame::encode`] wrote.
    ///
    /// # Errors
    /// [`WireError::LiveMap`] when it is cut short, its header cannot be read or is longer than
    /// [`MAX_LIVE_HEADER_BYTES`], or its picture is not a PNG or is larger than
    /// [`MAX_LIVE_PNG_BYTES`].
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        let bad = |message: String| WireError::LiveMap { message };
        if bytes.len() < 8 || &bytes[..4] != LIVE_MAGIC {
            return Err(bad(format!(
                "{} bytes that do not start with SCL1 and a length",
                bytes.len()
            )));
        }
        let n = u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]) as usize;
        if n > MAX_LIVE_HEADER_BYTES {
            return Err(bad(format!(
                "a header of {n} bytes (at most {MAX_LIVE_HEADER_BYTES})"
            )));
        }
        let Some(json) = bytes.get(8..8 + n) else {
            return Err(bad(format!(
                "a header of {n} bytes is announced, {} are left",
                bytes.len() - 8
            )));
        };
        let header: LiveHeader = serde_json::from_slice(json)
            .map_err(|e| bad(format!("the header cannot be read: {e}")))?;
        let png = &bytes[8 + n..];
        if png.len() > MAX_LIVE_PNG_BYTES {
            return Err(bad(format!(
                "a PNG of {} bytes (at most {MAX_LIVE_PNG_BYTES})",
                png.len()
            )));
        }
        if !png.starts_with(&PNG_SIGNATURE) {
            return Err(bad(format!(
                "the {} bytes after the header are not a PNG",
                png.len()
            )));
        }
        Ok(Self {
            header,
            png: png.to_vec(),
        })
    }
}

/// An `f32` that JSON may carry as `null` (serde_json writes a non-finite float so): NaN.
fn f32_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f32, D::Error> {
    Ok(Option::<f32>::deserialize(d)?.unwrap_or(f32::NAN))
}

/// Three of [`f32_or_nan`].
fn f32x3_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f32; 3], D::Error> {
    Ok(<[Option<f32>; 3]>::deserialize(d)?.map(|v| v.unwrap_or(f32::NAN)))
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
            source: ItemSource::Generated {
                episodes: 4,
                house: None,
            },
            config_hash: config_hash(&toml),
            traceparent: None,
            config_toml: toml,
        };
        assert!(item.verify().is_ok());
        assert_eq!(WorkItem::from_json(&item.to_json()).unwrap(), item);
        item.config_toml.push_str("[x]\n");
        let e = item.verify().unwrap_err().to_string();
        assert!(e.contains("r1/2") && e.contains("refused"), "{e}");
        assert!(WorkItem::from_json(b"{").is_err());
    }

    fn live_frame(goal: String, frontiers: Vec<(u32, f32)>, png_tail: Vec<u8>) -> LiveFrame {
        let mut png = PNG_SIGNATURE.to_vec();
        png.extend(png_tail);
        LiveFrame {
            header: LiveHeader {
                run: "scope-goat-s0-1".into(),
                episode: 2,
                step: 17,
                subtask: 1,
                goal,
                agent: [1.5, 0.0, -2.25],
                frontiers: frontiers
                    .into_iter()
                    .map(|(id, value)| LiveMapFrontier {
                        id,
                        centroid: [value, 0.1, -value],
                        value,
                    })
                    .collect(),
                worker: "w-1".into(),
            },
            png,
        }
    }

    #[test]
    fn a_live_frame_refuses_what_is_not_a_bounded_png_with_a_header() {
        let f = live_frame("chair".into(), vec![(1, 0.5)], vec![1, 2, 3]);
        let bytes = f.encode();
        assert_eq!(&bytes[..4], b"SCL1");
        assert_eq!(LiveFrame::decode(&bytes).unwrap(), f);
        let dbg = format!("{f:?}");
        assert!(
            dbg.contains("png_bytes: 11") && !dbg.contains("137"),
            "{dbg}"
        );
        // Not a PNG after the header.
        let mut not_png = f.clone();
        not_png.png = b"GIF89a..".to_vec();
        let e = LiveFrame::decode(&not_png.encode())
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a PNG"), "{e}");
        // Too large a PNG, too long a header, another magic, a header that is not one.
        let mut big = f.clone();
        big.png.resize(MAX_LIVE_PNG_BYTES + 1, 0);
        assert!(LiveFrame::decode(&big.encode()).is_err());
        let mut long = bytes.clone();
        long[4..8].copy_from_slice(&((MAX_LIVE_HEADER_BYTES + 1) as u32).to_le_bytes());
        let e = LiveFrame::decode(&long).unwrap_err().to_string();
        assert!(e.contains("at most"), "{e}");
        let mut magic = bytes.clone();
        magic[3] = b'2';
        assert!(LiveFrame::decode(&magic).is_err());
        let mut garbled = bytes.clone();
        garbled[8] = b'[';
        assert!(LiveFrame::decode(&garbled).is_err());
    }

    #[test]
    fn non_finite_numbers_of_a_live_frame_come_back_as_nan() {
        let mut f = live_frame("x".into(), vec![(4, f32::NAN), (5, f32::INFINITY)], vec![]);
        f.header.agent = [f32::NAN, 1.0, 2.0];
        let back = LiveFrame::decode(&f.encode()).unwrap();
        assert!(back.header.agent[0].is_nan() && back.header.agent[1] == 1.0);
        assert!(back.header.frontiers.iter().all(|fr| fr.value.is_nan()));
        assert_eq!(back.header.frontiers[1].id, 5);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// Any live frame comes back as it went; any truncation of it is an error, never a
        /// panic.
        #[test]
        fn live_frame_round_trips_and_truncations_fail(
            goal in "\\PC{0,40}",
            frontiers in prop::collection::vec((any::<u32>(), -1e6f32..1e6), 0..20),
            png_tail in prop::collection::vec(any::<u8>(), 0..300),
            cut in any::<prop::sample::Index>(),
        ) {
            let f = live_frame(goal, frontiers, png_tail);
            let bytes = f.encode();
            prop_assert_eq!(LiveFrame::decode(&bytes).unwrap(), f);
            // Every cut before the end of the PNG's signature is refused (the PNG runs to the
            // end of the message: a cut inside it is the PNG decoder's to notice).
            let header = u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]) as usize;
            let n = cut.index(8 + header + PNG_SIGNATURE.len());
            prop_assert!(LiveFrame::decode(&bytes[..n]).is_err());
        }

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
