//! The cassette: the on-disk record of exchanges that `record` mode writes and `replay` mode
//! answers from.

use super::VlmError;
use crate::request::{CallKind, RequestHash, VlmResponse};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

#[derive(Serialize, Deserialize)]
struct CassetteLine {
    hash: String,
    kind: CallKind,
    response: VlmResponse,
}

/// The on-disk record of exchanges: JSON lines `{hash, kind, response}`, one per request hash,
/// appended and flushed as each answer arrives (a crash loses at most the line being written,
/// and a torn last line is skipped on load).
#[derive(Debug)]
pub struct Cassette {
    pub(super) path: PathBuf,
    map: Mutex<HashMap<RequestHash, VlmResponse>>,
    file: Mutex<Option<std::fs::File>>,
}

impl Cassette {
    /// Opens a cassette; `writable` opens it for appending (created if missing), otherwise it
    /// must exist.
    ///
    /// # Errors
    /// [`VlmError::Cassette`] naming the file.
    pub fn open(path: &Path, writable: bool) -> Result<Self, VlmError> {
        let err = |message: String| VlmError::Cassette {
            path: path.to_owned(),
            message,
        };
        let mut map = HashMap::new();
        match std::fs::File::open(path) {
            Ok(f) => {
                for (i, line) in std::io::BufReader::new(f).lines().enumerate() {
                    let line = line.map_err(|e| err(e.to_string()))?;
                    if line.trim().is_empty() {
                        continue;
                    }
                    match serde_json::from_str::<CassetteLine>(&line) {
                        Ok(l) => match RequestHash::from_hex(&l.hash) {
                            Some(h) => {
                                map.entry(h).or_insert(l.response);
                            }
                            None => {
                                tracing::warn!(path = %path.display(), line = i + 1, "cassette line with a bad hash skipped")
                            }
                        },
                        Err(e) => {
                            tracing::warn!(path = %path.display(), line = i + 1, error = %e, "unreadable cassette line skipped");
                        }
                    }
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound && writable => {}
            Err(e) => return Err(err(format!("cannot open: {e}"))),
        }
        let file = if writable {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .map_err(|e| err(format!("cannot create directory: {e}")))?;
            }
            let f = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(path)
                .map_err(|e| err(format!("cannot open for appending: {e}")))?;
            Some(f)
        } else {
            None
        };
        Ok(Self {
            path: path.to_owned(),
            map: Mutex::new(map),
            file: Mutex::new(file),
        })
    }

    /// The recorded answer for a hash.
    pub fn get(&self, hash: &RequestHash) -> Option<VlmResponse> {
        self.map
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(hash)
            .cloned()
    }

    /// Number of recorded exchanges.
    pub fn len(&self) -> usize {
        self.map.lock().unwrap_or_else(|e| e.into_inner()).len()
    }

    /// Whether nothing is recorded.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Records an exchange unless its hash is already there; returns whether it was written.
    ///
    /// # Errors
    /// [`VlmError::Cassette`] when the line cannot be written.
    pub fn record(
        &self,
        hash: RequestHash,
        kind: CallKind,
        resp: &VlmResponse,
    ) -> Result<bool, VlmError> {
        let mut map = self.map.lock().unwrap_or_else(|e| e.into_inner());
        if map.contains_key(&hash) {
            return Ok(false);
        }
        let mut line = serde_json::to_string(&CassetteLine {
            hash: hash.to_string(),
            kind,
            response: resp.clone(),
        })
        .map_err(|e| VlmError::Cassette {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
        line.push('\n');
        let mut file = self.file.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(f) = file.as_mut() {
            f.write_all(line.as_bytes())
                .and_then(|_| f.flush())
                .map_err(|e| VlmError::Cassette {
                    path: self.path.clone(),
                    message: format!("cannot write: {e}"),
                })?;
        }
        map.insert(hash, resp.clone());
        Ok(true)
    }
}
