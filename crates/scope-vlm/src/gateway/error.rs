//! Why a gateway call fails: [`VlmError`] for a call, [`AskError`] for a parsed call.

use crate::backend::BackendError;
use crate::parse::ParseError;
use crate::request::{CallKind, RequestHash};
use std::path::PathBuf;
use std::time::Duration;

/// Why a call through the gateway failed.
#[derive(Debug, thiserror::Error)]
pub enum VlmError {
    /// The backend failed for good (a final error, or the last of `attempts` attempts).
    #[error("{kind} call {hash} failed after {attempts} attempt(s): {source}")]
    Backend {
        /// Call kind.
        kind: CallKind,
        /// Request hash.
        hash: RequestHash,
        /// Attempts made.
        attempts: u32,
        /// The last error.
        source: BackendError,
    },
    /// The per-call deadline passed.
    #[error("{kind} call {hash} missed its deadline of {:.1} s after {attempts} attempt(s){}", after.as_secs_f64(), last.as_ref().map(|l| format!("; last error: {l}")).unwrap_or_default())]
    Deadline {
        /// Call kind.
        kind: CallKind,
        /// Request hash.
        hash: RequestHash,
        /// Attempts made.
        attempts: u32,
        /// The deadline.
        after: Duration,
        /// The last backend error, if any.
        last: Option<BackendError>,
    },
    /// Replay mode and the cassette has no answer for this request.
    #[error(
        "cassette {path} has no answer for {kind} request {hash} (replay mode never calls the backend)"
    )]
    CassetteMiss {
        /// Call kind.
        kind: CallKind,
        /// Request hash.
        hash: RequestHash,
        /// The cassette file.
        path: PathBuf,
    },
    /// The cassette could not be read or written.
    #[error("cassette {path}: {message}")]
    Cassette {
        /// The cassette file.
        path: PathBuf,
        /// What failed.
        message: String,
    },
    /// The gateway could not be built (backend set-up).
    #[error("cannot set up the VLM backend: {0}")]
    Setup(String),
}

/// Why [`Gateway::call_parsed`](super::Gateway::call_parsed) failed.
#[derive(Debug, thiserror::Error)]
pub enum AskError {
    /// The call itself failed.
    #[error(transparent)]
    Vlm(#[from] VlmError),
    /// Every answer was unusable.
    #[error("{asks} answer(s) could not be used; last: {last} (answer: {answer:?})")]
    Unparseable {
        /// Asks made.
        asks: u32,
        /// The last parse error.
        last: ParseError,
        /// The last answer text.
        answer: String,
    },
}
