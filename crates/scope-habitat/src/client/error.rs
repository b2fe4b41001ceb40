//! The errors of the bridge client and process, and the typed error of a non-OK reply.

use super::*;

/// Errors of the bridge client and process. Server-side failures carry the request kind and
/// the server's message (the reply body's `error`).
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// iceoryx2 refused a step (node, service, port, loan, send, receive).
    #[error("bridge {prefix}: iceoryx2 failed to {what}: {detail}")]
    Iceoryx2 {
        /// The service prefix.
        prefix: String,
        /// The step (`create the node`, `open P/frames`, ...).
        what: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// The bridge's services or its server port did not appear in time.
    #[error("bridge {prefix}: not ready after {seconds:.1} s: {detail}")]
    ConnectTimeout {
        /// The service prefix.
        prefix: String,
        /// The connect timeout (seconds).
        seconds: f64,
        /// What was missing.
        detail: String,
    },
    /// A request got no answer in time (a hung or overloaded bridge).
    #[error("bridge request {kind} timed out after {seconds:.1} s")]
    Timeout {
        /// The request kind.
        kind: Kind,
        /// The timeout (seconds).
        seconds: f64,
    },
    /// The bridge went away (its process is gone, or the request reached no server).
    #[error("bridge request {kind}: the bridge is gone: {detail}")]
    Disconnected {
        /// The request kind.
        kind: Kind,
        /// What shows it.
        detail: String,
    },
    /// The bridge speaks another protocol, runs another iceoryx2, another habitat-sim, or
    /// uses other header types.
    #[error("bridge version mismatch: {what} is {found:?}, this client needs {expected:?}")]
    Version {
        /// What differs (`protocol`, `iceoryx2`, `habitat_sim`, a header type).
        what: String,
        /// What this crate needs.
        expected: String,
        /// What the bridge reported.
        found: String,
    },
    /// A reply or frame that does not follow `docs/bridge.md`.
    #[error("bridge request {kind}: malformed reply: {detail}")]
    BadReply {
        /// The request kind.
        kind: Kind,
        /// What is wrong.
        detail: String,
    },
    /// Status 1: the server rejected the request's body.
    #[error("bridge request {kind}: bad request: {message}")]
    BadRequest {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
    },
    /// Status 2: the server does not know the kind.
    #[error("bridge request {kind}: unknown kind: {message}")]
    UnknownKind {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
    },
    /// Status 3: the server speaks another protocol.
    #[error("bridge request {kind}: protocol mismatch: {message}")]
    ProtocolMismatch {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
    },
    /// Status 4: a scene query before any `load_scene`.
    #[error("bridge request {kind}: no scene loaded: {message}")]
    NoScene {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
    },
    /// Status 5: the scene could not be loaded.
    #[error("bridge request {kind}: scene load failed: {message} (missing: {missing:?})")]
    SceneLoadFailed {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
        /// Files the server found missing.
        missing: Vec<String>,
    },
    /// Status 6: no navigable path.
    #[error("bridge request {kind}: unreachable: {message}")]
    Unreachable {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
    },
    /// Status 7: nothing navigable near the point.
    #[error("bridge request {kind}: off the navmesh: {message}")]
    OffNavmesh {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
    },
    /// Status 8: random sampling failed.
    #[error("bridge request {kind}: sampling failed: {message}")]
    SampleFailed {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
    },
    /// Status 9: habitat failed to render.
    #[error("bridge request {kind}: render failed: {message}")]
    RenderFailed {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
    },
    /// Status 10 (or an unknown code): any other server failure.
    #[error("bridge request {kind}: server error (status {code}): {message}")]
    Internal {
        /// The request kind.
        kind: Kind,
        /// The status code.
        code: u32,
        /// The server's message.
        message: String,
    },
    /// The bridge process went away while the client waited for its services.
    #[error("bridge {prefix}: {detail}")]
    Exited {
        /// The service prefix.
        prefix: String,
        /// What happened (e.g. its exit status).
        detail: String,
    },
    /// The interpreter could not be run (or waited on).
    #[error("cannot run the bridge interpreter {python:?}: {source}")]
    Spawn {
        /// The interpreter (`world.habitat.python`).
        python: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The bridge exited 3: `habitat_sim` cannot be imported by the interpreter.
    #[error(
        "habitat_sim cannot be imported by {python:?} (the bridge exited 3): install habitat-sim \
         0.2.5 into that interpreter or point world.habitat.python at one that has it; its \
         stderr:\n{stderr_tail}"
    )]
    HabitatSimMissing {
        /// The interpreter (`world.habitat.python`).
        python: String,
        /// The last lines of the bridge's stderr.
        stderr_tail: String,
    },
    /// The bridge exited 5: the interpreter has no iceoryx2, or another version than
    /// [`crate::protocol::ICEORYX2_VERSION`] (iceoryx2's shared memory checks the exact one).
    #[error(
        "the bridge interpreter {python:?} has no iceoryx2 {expected} (the bridge exited 5; \
         iceoryx2's shared memory checks the exact version on both sides): install it with \
         `{python} -m pip install iceoryx2=={expected}` or `pip install ./bridge`; its \
         stderr:\n{stderr_tail}"
    )]
    Iceoryx2Mismatch {
        /// The interpreter (`world.habitat.python`).
        python: String,
        /// The version this build needs.
        expected: &'static str,
        /// The last lines of the bridge's stderr (naming the version it found).
        stderr_tail: String,
    },
    /// The bridge exited before serving.
    #[error("the bridge ({python:?}) exited before serving ({status}); its stderr:\n{stderr_tail}")]
    StartFailed {
        /// The interpreter (`world.habitat.python`).
        python: String,
        /// The exit status, printed.
        status: String,
        /// The exit code (`None`: killed by a signal).
        code: Option<i32>,
        /// The last lines of the bridge's stderr.
        stderr_tail: String,
    },
}

/// The typed error of a non-OK reply.
pub(super) fn status_error(kind: Kind, code: u32, body: &serde_json::Value) -> BridgeError {
    let message = body
        .get("error")
        .and_then(|m| m.as_str())
        .unwrap_or("")
        .to_owned();
    match Status::from_code(code) {
        Status::BadRequest => BridgeError::BadRequest { kind, message },
        Status::UnknownKind => BridgeError::UnknownKind { kind, message },
        Status::ProtocolMismatch => BridgeError::ProtocolMismatch { kind, message },
        Status::NoScene => BridgeError::NoScene { kind, message },
        Status::SceneLoadFailed => BridgeError::SceneLoadFailed {
            kind,
            message,
            missing: body
                .get("missing")
                .and_then(|m| m.as_array())
                .map(|a| {
                    a.iter()
                        .filter_map(|v| v.as_str().map(str::to_owned))
                        .collect()
                })
                .unwrap_or_default(),
        },
        Status::Unreachable => BridgeError::Unreachable { kind, message },
        Status::OffNavmesh => BridgeError::OffNavmesh { kind, message },
        Status::SampleFailed => BridgeError::SampleFailed { kind, message },
        Status::RenderFailed => BridgeError::RenderFailed { kind, message },
        Status::Ok | Status::Internal | Status::Other(_) => BridgeError::Internal {
            kind,
            code,
            message,
        },
    }
}
