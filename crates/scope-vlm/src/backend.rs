//! The backend seam: anything that answers a [`VlmRequest`] — the in-process surrogate, the
//! OpenAI-compatible client, a test double — implements [`VlmBackend`]. Failures are typed
//! [`BackendError`]s so the gateway can decide what to retry; no variant ever carries an API key.

use crate::request::{VlmRequest, VlmResponse};
use std::future::Future;
use std::pin::Pin;
use std::time::Duration;

/// A boxed, sendable future (the trait must stay object-safe).
pub type BoxFuture<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// Why a backend could not answer. Messages end with the URL or backend name; none contains the
/// API key (bodies are scrubbed of it before they are quoted).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum BackendError {
    /// 401: the key is missing or wrong.
    #[error("unauthorized (401): check the API key variable: {url}")]
    Unauthorized {
        /// The endpoint.
        url: String,
    },
    /// 403: the key may not use this model or endpoint.
    #[error("forbidden (403): {url}")]
    Forbidden {
        /// The endpoint.
        url: String,
    },
    /// 404: wrong base URL or unknown model.
    #[error("not found (404): check vlm.openai.base_url and model: {url}")]
    NotFound {
        /// The endpoint.
        url: String,
    },
    /// 429: rate limited, with the server's `Retry-After` if it sent one.
    #[error("rate limited (429){}: {url}", retry_after.map(|d| format!(", retry after {:.1} s", d.as_secs_f64())).unwrap_or_default())]
    RateLimited {
        /// The server's `Retry-After`.
        retry_after: Option<Duration>,
        /// The endpoint.
        url: String,
    },
    /// 5xx.
    #[error("server error ({status}): {snippet}: {url}")]
    Server {
        /// HTTP status.
        status: u16,
        /// Start of the body, scrubbed.
        snippet: String,
        /// The endpoint.
        url: String,
    },
    /// Another 4xx (400, 413, 422...): the request itself is wrong; retrying will not help.
    #[error("request rejected ({status}): {snippet}: {url}")]
    BadRequest {
        /// HTTP status.
        status: u16,
        /// Start of the body, scrubbed.
        snippet: String,
        /// The endpoint.
        url: String,
    },
    /// No answer within the timeout.
    #[error("timed out after {:.1} s: {url}", after.as_secs_f64())]
    Timeout {
        /// How long it waited.
        after: Duration,
        /// The endpoint.
        url: String,
    },
    /// The connection failed.
    #[error("connection failed: {message}: {url}")]
    Connect {
        /// The transport's message.
        message: String,
        /// The endpoint.
        url: String,
    },
    /// The body is not the expected JSON (truncated, not chat-completions, no choices).
    #[error("malformed response: {message}: {url}")]
    Malformed {
        /// What is wrong.
        message: String,
        /// The endpoint.
        url: String,
    },
    /// The request could not be built (an image could not be encoded).
    #[error("cannot build the request: {message}")]
    Encode {
        /// What failed.
        message: String,
    },
}

impl BackendError {
    /// Whether another attempt may succeed (429, 5xx, timeouts, connection errors, malformed
    /// bodies); 401/403/404/other 4xx and encoding failures are final.
    pub fn is_retryable(&self) -> bool {
        matches!(
            self,
            BackendError::RateLimited { .. }
                | BackendError::Server { .. }
                | BackendError::Timeout { .. }
                | BackendError::Connect { .. }
                | BackendError::Malformed { .. }
        )
    }

    /// Whether the failure says something about the backend's health (counts for the breaker):
    /// 5xx, timeouts, connection errors and malformed bodies, not rate limits.
    pub fn counts_for_breaker(&self) -> bool {
        matches!(
            self,
            BackendError::Server { .. }
                | BackendError::Timeout { .. }
                | BackendError::Connect { .. }
                | BackendError::Malformed { .. }
        )
    }

    /// A short stable label (`rate_limited`, `server`...) for metrics and ledgers.
    pub fn label(&self) -> &'static str {
        match self {
            BackendError::Unauthorized { .. } => "unauthorized",
            BackendError::Forbidden { .. } => "forbidden",
            BackendError::NotFound { .. } => "not_found",
            BackendError::RateLimited { .. } => "rate_limited",
            BackendError::Server { .. } => "server",
            BackendError::BadRequest { .. } => "bad_request",
            BackendError::Timeout { .. } => "timeout",
            BackendError::Connect { .. } => "connect",
            BackendError::Malformed { .. } => "malformed",
            BackendError::Encode { .. } => "encode",
        }
    }
}

/// Something that answers VLM requests.
pub trait VlmBackend: Send + Sync + std::fmt::Debug {
    /// The model name used for accounting (the price-table key).
    fn model(&self) -> &str;

    /// Answers one request (one attempt; retries are the gateway's job).
    fn call<'a>(&'a self, req: &'a VlmRequest) -> BoxFuture<'a, Result<VlmResponse, BackendError>>;

    /// Whether the backend encodes the request's images itself to send them (through the
    /// gateway's shared encoder): then a transcript encodes them before the call, and the
    /// backend finds them cached; otherwise the transcript's encoding can run beside the call.
    fn encodes_images(&self) -> bool {
        false
    }
}
