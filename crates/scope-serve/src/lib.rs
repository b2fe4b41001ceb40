//! The evaluation daemon behind `scope serve`: a long-running process that takes evaluation runs
//! over a JSON HTTP API, runs them (several at once, sharing the VLM gateway and its limits),
//! keeps every result in the SQLite store, resumes runs that were running when it restarts,
//! streams live progress as Server-Sent Events, serves a dashboard with live top-down maps and a
//! page per episode (what it sees, its frontiers and values, its last decision), and exposes
//! Prometheus metrics.
//!
//! Parts: [`request`] (what a submission may ask for, resolved into configurations), [`hub`]
//! (live state shared by the run manager and the HTTP side: progress, live maps, the sights of
//! running episodes, events, errors), [`engine`] (the run manager: its own actix System where
//! the episodes' actors run), [`auth`] (bind policy, bearer tokens, id checks) and [`api`] (the
//! HTTP routes). The API is described by the OpenAPI document served at `/openapi.json`.
#![warn(missing_docs)]

pub mod api;
pub mod auth;
mod cluster;
pub mod engine;
pub mod hub;
pub mod request;

pub use api::{ServeOptions, serve};

/// Errors that stop the daemon (start-up or shutdown); per-run failures never do.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// A non-loopback bind without a bearer token.
    #[error(
        "daemon.bind = {bind} is not a loopback address: set a bearer token in the environment variable {env} (daemon.token_env) or bind 127.0.0.1"
    )]
    TokenRequired {
        /// The address.
        bind: String,
        /// The variable that must hold the token.
        env: String,
    },
    /// The address could not be bound.
    #[error("cannot listen on {bind}: {source}")]
    Bind {
        /// The address.
        bind: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The result store could not be opened.
    #[error("result store: {0}")]
    Store(#[from] scope_eval::store::StoreError),
    /// The run manager could not start.
    #[error("cannot start the run manager: {0}")]
    Engine(String),
    /// The HTTP server failed while running.
    #[error("the HTTP server failed: {0}")]
    Server(std::io::Error),
}
