//! The gateway every VLM call of every episode goes through, one per process.
//!
//! In order, a call: answers from the cassette in `replay` / `record-or-replay` mode (a replay
//! miss is an error naming the request); waits for the circuit breaker when it is open (one probe
//! passes when it half-opens); takes a slot of the global concurrency limit; takes one request
//! from the requests-per-minute bucket and its estimated tokens from the tokens-per-minute bucket;
//! makes one attempt under the attempt timeout; on a retryable failure sleeps the backoff
//! (exponential with jitter) or the server's `Retry-After`, and tries again — all bounded by the
//! per-call deadline. An answer is accounted (tokens, cost from the price table) and recorded in
//! the cassette once per request hash; a failure is recorded in the failure ledger. Every call
//! ends answered or failed, never lost.
//!
//! All waiting uses `tokio::time`, so tests run with paused time.
//!
//! Metrics (the `metrics` facade; no-ops until the binary installs a recorder), names relied on
//! by the daemon and the Grafana dashboard: `scope_vlm_calls_in_flight{kind}`,
//! `scope_vlm_calls_total{kind,status=ok|failed|cassette}`, `scope_vlm_latency_seconds{kind}`
//! (calls answered by the backend), `scope_vlm_tokens_total{kind,direction=input|output}`,
//! `scope_vlm_cost_usd_total{kind}`, `scope_vlm_retries_total{kind,reason}`,
//! `scope_vlm_breaker_open` (0/1) and `scope_vlm_breaker_opened_total`.

mod breaker;
mod bucket;
mod cassette;
mod error;
mod gate;
mod stats;
#[cfg(test)]
mod tests;

pub use cassette::Cassette;
pub use error::{AskError, VlmError};
pub use stats::{FailureRecord, GatewayStats, KindStats};

use crate::backend::{BackendError, VlmBackend};
use crate::parse::ParseError;
use crate::request::{RequestHash, VlmRequest, VlmResponse};
use breaker::{Breaker, BreakerState};
use bucket::TokenBucket;
use gate::Gate;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use scope_core::config::{CassetteMode, GatewayConfig, ModelPrice, VlmConfig};
use stats::{InFlight, error_type, record_call_metrics};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use tokio::time::Instant;

/// A successful call.
#[derive(Clone, Debug)]
pub struct GatewayAnswer {
    /// The answer.
    pub response: VlmResponse,
    /// The request hash (the cassette key).
    pub hash: RequestHash,
    /// Backend attempts made (0 when answered from the cassette).
    pub attempts: u32,
    /// Whether it came from the cassette.
    pub from_cassette: bool,
    /// Cost of this call (USD).
    pub cost_usd: f64,
    /// Time from the call to the answer, waits included.
    pub latency: Duration,
}

/// A part of an endpoint's limits (see [`Gateway::set_share`]): calls in flight, requests and
/// tokens per minute.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct LimitShare {
    /// Calls in flight.
    pub max_concurrent: u32,
    /// Requests per minute (0 where the endpoint has no such limit).
    pub requests_per_minute: u32,
    /// Tokens per minute (0 where the endpoint has no such limit).
    pub tokens_per_minute: u32,
}

/// The process-wide VLM gateway.
#[derive(Debug)]
pub struct Gateway {
    backend: Arc<dyn VlmBackend>,
    cfg: GatewayConfig,
    prices: BTreeMap<String, ModelPrice>,
    gate: Gate,
    rpm: Option<TokenBucket>,
    tpm: Option<TokenBucket>,
    breaker: Mutex<Breaker>,
    cassette: Option<Cassette>,
    encoder: Arc<crate::encode::ImageEncoder>,
    stats: Mutex<GatewayStats>,
    jitter: Mutex<ChaCha8Rng>,
    warned_price: AtomicBool,
}

/// A parsed answer from [`Gateway::call_parsed`].
#[derive(Clone, Debug)]
pub struct Parsed<T> {
    /// The parsed value.
    pub value: T,
    /// The raw answer that parsed.
    pub answer: GatewayAnswer,
    /// Asks made (1 = the first answer parsed).
    pub asks: u32,
}

impl Gateway {
    /// A gateway over `backend` with the `[vlm]` settings (opens the cassette).
    ///
    /// # Errors
    /// [`VlmError::Cassette`] when the cassette cannot be opened.
    pub fn new(backend: Arc<dyn VlmBackend>, cfg: &VlmConfig) -> Result<Self, VlmError> {
        let encoder = Arc::new(crate::encode::ImageEncoder::new(cfg));
        Self::with_encoder(backend, cfg, encoder)
    }

    /// A gateway over `backend` whose transcripts encode images through `encoder` (the HTTP
    /// client's own, so an image is encoded once for both).
    ///
    /// # Errors
    /// [`VlmError::Cassette`] when the cassette cannot be opened.
    pub fn with_encoder(
        backend: Arc<dyn VlmBackend>,
        cfg: &VlmConfig,
        encoder: Arc<crate::encode::ImageEncoder>,
    ) -> Result<Self, VlmError> {
        let g = &cfg.gateway;
        let cassette = match g.cassette {
            CassetteMode::Off => None,
            CassetteMode::Replay => Some(Cassette::open(Path::new(&g.cassette_path), false)?),
            CassetteMode::Record | CassetteMode::RecordOrReplay => {
                Some(Cassette::open(Path::new(&g.cassette_path), true)?)
            }
        };
        metrics::gauge!("scope_vlm_breaker_open").set(0.0);
        Ok(Self {
            backend,
            cfg: g.clone(),
            prices: cfg.prices.clone(),
            gate: Gate::new(g.max_concurrent.max(1) as usize),
            rpm: TokenBucket::per_minute(g.requests_per_minute),
            tpm: TokenBucket::per_minute(g.tokens_per_minute),
            breaker: Mutex::new(Breaker {
                threshold: g.breaker_failures,
                open_for: Duration::from_secs_f32(g.breaker_open_s),
                probe_timeout: Duration::from_secs_f32(g.attempt_timeout_s),
                state: BreakerState::Closed { failures: 0 },
                unhealthy_since: None,
            }),
            cassette,
            encoder,
            stats: Mutex::new(GatewayStats::default()),
            jitter: Mutex::new(ChaCha8Rng::seed_from_u64(0x5c0e)),
            warned_price: AtomicBool::new(false),
        })
    }

    /// The endpoint's limits as configured (`[vlm.gateway]`: `max_concurrent`,
    /// `requests_per_minute`, `tokens_per_minute`; 0 rates are no limit).
    pub fn limits(&self) -> LimitShare {
        LimitShare {
            max_concurrent: self.cfg.max_concurrent.max(1),
            requests_per_minute: self.cfg.requests_per_minute,
            tokens_per_minute: self.cfg.tokens_per_minute,
        }
    }

    /// Limits this gateway to `share` of its endpoint's limits (a cluster worker's share, set
    /// by the coordinator so that the workers' shares never add up to more than the limits).
    /// A rate the configuration leaves unlimited stays unlimited; a zero share of a limited
    /// one lets nothing through until it is raised. Calls already running are not cut:
    /// shrinking the in-flight share takes effect as they return.
    pub fn set_share(&self, share: LimitShare) {
        self.gate.resize(share.max_concurrent as usize);
        if let Some(b) = &self.rpm {
            b.set_per_minute(share.requests_per_minute);
        }
        if let Some(b) = &self.tpm {
            b.set_per_minute(share.tokens_per_minute);
        }
    }

    /// The longest one attempt of a call may run (`vlm.gateway.attempt_timeout_s`).
    pub fn attempt_timeout(&self) -> Duration {
        Duration::from_secs_f32(self.cfg.attempt_timeout_s)
    }

    /// The in-flight share now in force.
    pub fn in_flight_limit(&self) -> u32 {
        self.gate.size() as u32
    }

    /// Calls holding an in-flight slot now (attempts under way, retries' waits excluded).
    pub fn in_flight(&self) -> u32 {
        self.gate.in_flight() as u32
    }

    /// The gateway `[vlm]` describes: the in-process surrogate or the `openai` client.
    ///
    /// # Errors
    /// [`VlmError::Setup`] or [`VlmError::Cassette`].
    pub fn from_config(cfg: &VlmConfig) -> Result<Self, VlmError> {
        let enc = Arc::new(crate::encode::ImageEncoder::new(cfg));
        let backend: Arc<dyn VlmBackend> = match cfg.backend {
            scope_core::config::VlmBackendKind::Surrogate => {
                Arc::new(crate::surrogate::Surrogate::new(&cfg.surrogate))
            }
            scope_core::config::VlmBackendKind::Openai => Arc::new(
                crate::openai::OpenAiBackend::new(cfg, enc.clone())
                    .map_err(|e| VlmError::Setup(e.to_string()))?,
            ),
        };
        Self::with_encoder(backend, cfg, enc)
    }

    /// The transcript of `req`: its prompt text with image placeholders and its images encoded
    /// as the HTTP backend sends them (through the encoder it shares), so their hashes are the
    /// hashes of what a server receives. Encodes what is not cached yet (CPU work: call it off
    /// the async threads, or use [`Gateway::cached_transcript`] first).
    ///
    /// # Errors
    /// [`crate::encode::EncodeError`] for an image without pixels or a codec failure.
    pub fn transcript(
        &self,
        req: &VlmRequest,
    ) -> Result<crate::transcript::Transcript, crate::encode::EncodeError> {
        crate::transcript::Transcript::of(req, &self.encoder)
    }

    /// The transcript of `req` when every image's encoding is cached (no encoding work).
    pub fn cached_transcript(&self, req: &VlmRequest) -> Option<crate::transcript::Transcript> {
        crate::transcript::Transcript::cached(req, &self.encoder)
    }

    /// Whether the backend encodes images itself ([`VlmBackend::encodes_images`]).
    pub fn backend_encodes_images(&self) -> bool {
        self.backend.encodes_images()
    }

    /// The image encoder transcripts (and the HTTP client) use.
    pub fn encoder(&self) -> &Arc<crate::encode::ImageEncoder> {
        &self.encoder
    }

    /// The backend.
    pub fn backend(&self) -> &Arc<dyn VlmBackend> {
        &self.backend
    }

    /// The cassette, when one is configured.
    pub fn cassette(&self) -> Option<&Cassette> {
        self.cassette.as_ref()
    }

    /// A snapshot of the counters.
    pub fn stats(&self) -> GatewayStats {
        self.lock_stats().clone()
    }

    /// How long the circuit breaker has been open (or half-open, its probes failing) without a
    /// call succeeding since; `None` while it is closed.
    pub fn breaker_open_for(&self) -> Option<Duration> {
        let since = self.lock_breaker().unhealthy_since?;
        Some(Instant::now().saturating_duration_since(since))
    }

    /// Calls failed for good so far (the length of the failure ledger).
    pub fn failure_count(&self) -> usize {
        self.lock_stats().failures.len()
    }

    /// The `index`-th failure of the ledger (0 = the first this gateway saw), if there is one.
    pub fn failure(&self, index: usize) -> Option<FailureRecord> {
        self.lock_stats().failures.get(index).cloned()
    }

    fn lock_breaker(&self) -> MutexGuard<'_, Breaker> {
        self.breaker.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The backoff before attempt `attempt + 1` (attempt counts from 1), jitter included.
    fn backoff(&self, attempt: u32) -> Duration {
        let base =
            self.cfg.backoff_base_s as f64 * 2f64.powi(attempt.saturating_sub(1).min(30) as i32);
        let b = base.min(self.cfg.backoff_max_s as f64);
        let j = self.cfg.backoff_jitter as f64;
        let u: f64 = self
            .jitter
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .random();
        Duration::from_secs_f64(b * (1.0 - j * u))
    }

    /// One call: cassette, breaker, limits, attempts with retries, accounting, recording.
    ///
    /// # Errors
    /// [`VlmError`]; every failure is also in [`GatewayStats::failures`].
    ///
    /// Each call runs in a `vlm.call` span with the OpenTelemetry GenAI attribute names
    /// (`gen_ai.operation.name`, `gen_ai.request.model`, `gen_ai.response.model`,
    /// `gen_ai.response.finish_reasons`, `gen_ai.usage.input_tokens`,
    /// `gen_ai.usage.output_tokens`, and `error.type` on failure) plus `scope.call_kind`,
    /// `scope.attempts` and `scope.from_cassette`. No request header or key is ever recorded.
    pub async fn call(&self, req: &VlmRequest) -> Result<GatewayAnswer, VlmError> {
        use tracing::Instrument as _;
        let kind = req.kind.as_str();
        let span = tracing::info_span!(
            "vlm.call",
            gen_ai.operation.name = "chat",
            gen_ai.request.model = req
                .sampling
                .model
                .as_deref()
                .unwrap_or(self.backend.model()),
            gen_ai.response.model = tracing::field::Empty,
            gen_ai.response.finish_reasons = tracing::field::Empty,
            gen_ai.usage.input_tokens = tracing::field::Empty,
            gen_ai.usage.output_tokens = tracing::field::Empty,
            "error.type" = tracing::field::Empty,
            scope.call_kind = kind,
            scope.attempts = tracing::field::Empty,
            scope.from_cassette = tracing::field::Empty,
        );
        let in_flight = InFlight::start(kind);
        let res = self.call_inner(req).instrument(span.clone()).await;
        drop(in_flight);
        record_call_metrics(kind, &res);
        match &res {
            Ok(a) => {
                span.record("gen_ai.response.model", a.response.model.as_str());
                if let Some(r) = &a.response.finish_reason {
                    span.record("gen_ai.response.finish_reasons", r.as_str());
                }
                span.record("gen_ai.usage.input_tokens", a.response.usage.prompt_tokens);
                span.record(
                    "gen_ai.usage.output_tokens",
                    a.response.usage.completion_tokens,
                );
                span.record("scope.attempts", a.attempts);
                span.record("scope.from_cassette", a.from_cassette);
            }
            Err(e) => {
                span.record("error.type", error_type(e));
            }
        }
        res
    }

    async fn call_inner(&self, req: &VlmRequest) -> Result<GatewayAnswer, VlmError> {
        let start = Instant::now();
        let kind = req.kind;
        {
            let mut s = self.lock_stats();
            s.calls += 1;
            s.per_kind.entry(kind).or_default().calls += 1;
        }
        let hash = if self.cassette.is_some() {
            req.hash()
        } else {
            RequestHash([0; 32])
        };
        if let Some(c) = &self.cassette
            && matches!(
                self.cfg.cassette,
                CassetteMode::Replay | CassetteMode::RecordOrReplay
            )
        {
            if let Some(resp) = c.get(&hash) {
                let latency = start.elapsed();
                let mut s = self.lock_stats();
                s.answered += 1;
                s.from_cassette += 1;
                let k = s.per_kind.entry(kind).or_default();
                k.answered += 1;
                k.latency_sum += latency;
                return Ok(GatewayAnswer {
                    response: resp,
                    hash,
                    attempts: 0,
                    from_cassette: true,
                    cost_usd: 0.0,
                    latency,
                });
            }
            if self.cfg.cassette == CassetteMode::Replay {
                let e = VlmError::CassetteMiss {
                    kind,
                    hash,
                    path: c.path.clone(),
                };
                return Err(self.finish_err(kind, hash, e));
            }
        }
        // Without a cassette the hash is only needed to name a failure.
        let name = |h: RequestHash| if h.0 == [0; 32] { req.hash() } else { h };
        match self.attempts(req, start).await {
            Ok((resp, attempts)) => {
                let latency = start.elapsed();
                let cost = self.cost(
                    &resp.model,
                    resp.usage.prompt_tokens,
                    resp.usage.completion_tokens,
                );
                if let Some(c) = &self.cassette
                    && let Err(e) = c.record(hash, kind, &resp)
                {
                    tracing::error!(error = %e, "cassette write failed; the answer is still used");
                }
                let mut s = self.lock_stats();
                s.answered += 1;
                s.prompt_tokens += resp.usage.prompt_tokens as u64;
                s.completion_tokens += resp.usage.completion_tokens as u64;
                s.cost_usd += cost;
                let k = s.per_kind.entry(kind).or_default();
                k.answered += 1;
                k.latency_sum += latency;
                Ok(GatewayAnswer {
                    response: resp,
                    hash,
                    attempts,
                    from_cassette: false,
                    cost_usd: cost,
                    latency,
                })
            }
            Err(mk) => {
                let h = name(hash);
                let e = mk(h);
                Err(self.finish_err(kind, h, e))
            }
        }
    }

    /// The attempt loop. On failure returns a constructor taking the hash (computed lazily).
    async fn attempts(
        &self,
        req: &VlmRequest,
        start: Instant,
    ) -> Result<(VlmResponse, u32), Box<dyn FnOnce(RequestHash) -> VlmError + Send>> {
        let kind = req.kind;
        let deadline_len = Duration::from_secs_f32(self.cfg.call_deadline_s);
        let deadline = start + deadline_len;
        let attempt_timeout = Duration::from_secs_f32(self.cfg.attempt_timeout_s);
        let retry_after_max = Duration::from_secs_f32(self.cfg.retry_after_max_s);
        let mut attempt = 0u32;
        let mut last: Option<BackendError> = None;
        let missed = |attempts: u32,
                      last: Option<BackendError>|
         -> Box<dyn FnOnce(RequestHash) -> VlmError + Send> {
            Box::new(move |hash| VlmError::Deadline {
                kind,
                hash,
                attempts,
                after: deadline_len,
                last,
            })
        };
        loop {
            let now = Instant::now();
            if now >= deadline {
                return Err(missed(attempt, last));
            }
            let gate = self.lock_breaker().check(now);
            if let Err(until) = gate {
                if until >= deadline {
                    tokio::time::sleep_until(deadline).await;
                    return Err(missed(attempt, last));
                }
                tokio::time::sleep_until(until).await;
                continue;
            }
            let Ok(Ok(permit)) = tokio::time::timeout_at(deadline, self.gate.acquire()).await
            else {
                self.lock_breaker().neutral();
                return Err(missed(attempt, last));
            };
            let limited = match (&self.rpm, &self.tpm) {
                (None, None) => true,
                (rpm, tpm) => {
                    let a = match rpm {
                        Some(b) => b.acquire(1.0, deadline).await,
                        None => true,
                    };
                    a && match tpm {
                        Some(b) => {
                            b.acquire(req.estimated_prompt_tokens() as f64, deadline)
                                .await
                        }
                        None => true,
                    }
                }
            };
            if !limited {
                drop(permit);
                self.lock_breaker().neutral();
                return Err(missed(attempt, last));
            }
            attempt += 1;
            self.lock_stats().attempts += 1;
            let attempt_deadline = (Instant::now() + attempt_timeout).min(deadline);
            let res = match tokio::time::timeout_at(attempt_deadline, self.backend.call(req)).await
            {
                Ok(r) => r,
                Err(_) => Err(BackendError::Timeout {
                    after: attempt_timeout.min(deadline.saturating_duration_since(now)),
                    url: format!("gateway attempt timeout ({})", self.backend.model()),
                }),
            };
            drop(permit);
            match res {
                Ok(resp) => {
                    self.lock_breaker().success();
                    if let Some(t) = &self.tpm {
                        let used = (resp.usage.prompt_tokens + resp.usage.completion_tokens) as f64;
                        t.adjust(used - req.estimated_prompt_tokens() as f64);
                    }
                    return Ok((resp, attempt));
                }
                Err(e) => {
                    let now = Instant::now();
                    {
                        let opened = if e.counts_for_breaker() {
                            self.lock_breaker().failure(now)
                        } else {
                            self.lock_breaker().neutral();
                            false
                        };
                        let mut s = self.lock_stats();
                        *s.attempt_failures.entry(e.label()).or_default() += 1;
                        if opened {
                            s.breaker_opens += 1;
                            metrics::gauge!("scope_vlm_breaker_open").set(1.0);
                            metrics::counter!("scope_vlm_breaker_opened_total").increment(1);
                            tracing::warn!(
                                backend = self.backend.model(),
                                "circuit breaker opened"
                            );
                        }
                    }
                    if !e.is_retryable() || attempt >= self.cfg.max_attempts {
                        let attempts = attempt;
                        return Err(Box::new(move |hash| VlmError::Backend {
                            kind,
                            hash,
                            attempts,
                            source: e,
                        }));
                    }
                    let wait = match &e {
                        BackendError::RateLimited {
                            retry_after: Some(d),
                            ..
                        } => (*d).min(retry_after_max),
                        _ => self.backoff(attempt),
                    };
                    tracing::debug!(kind = %kind, attempt, wait_s = wait.as_secs_f64(), error = %e, "vlm attempt failed; retrying");
                    let reason = e.label();
                    last = Some(e);
                    if now + wait >= deadline {
                        tokio::time::sleep_until(deadline).await;
                        return Err(missed(attempt, last));
                    }
                    metrics::counter!(
                        "scope_vlm_retries_total",
                        "kind" => kind.as_str(),
                        "reason" => reason
                    )
                    .increment(1);
                    tokio::time::sleep(wait).await;
                }
            }
        }
    }

    /// Calls and parses; an unusable answer is re-asked with the parser's corrective note, up to
    /// `max_asks` asks in all (METHOD.md §8: 5 for SCOPE, 3 for 3D-Mem).
    ///
    /// # Errors
    /// [`AskError::Vlm`] when a call fails, [`AskError::Unparseable`] when every answer was
    /// unusable.
    pub async fn call_parsed<T>(
        &self,
        req: VlmRequest,
        max_asks: u32,
        parse: impl Fn(&str) -> Result<T, ParseError>,
    ) -> Result<Parsed<T>, AskError> {
        let mut req = req;
        let mut asks = 0;
        loop {
            asks += 1;
            let answer = self.call(&req).await?;
            match parse(&answer.response.text) {
                Ok(value) => {
                    return Ok(Parsed {
                        value,
                        answer,
                        asks,
                    });
                }
                Err(pe) if asks >= max_asks.max(1) => {
                    return Err(AskError::Unparseable {
                        asks,
                        last: pe,
                        answer: answer.response.text,
                    });
                }
                Err(pe) => {
                    tracing::debug!(kind = %req.kind, note = %pe.note, "unusable answer; re-asking");
                    req = req.with_correction(&answer.response.text, &pe.note);
                }
            }
        }
    }
}
