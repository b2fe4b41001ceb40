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

use crate::backend::{BackendError, VlmBackend};
use crate::parse::ParseError;
use crate::request::{CallKind, RequestHash, VlmRequest, VlmResponse};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use scope_core::config::{CassetteMode, GatewayConfig, ModelPrice, VlmConfig};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use tokio::time::Instant;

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

/// One failed call in the ledger.
#[derive(Clone, Debug, PartialEq)]
pub struct FailureRecord {
    /// Request hash.
    pub hash: RequestHash,
    /// Call kind.
    pub kind: CallKind,
    /// The error, printed.
    pub error: String,
}

/// Per-kind counters.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct KindStats {
    /// Calls made.
    pub calls: u64,
    /// Calls answered.
    pub answered: u64,
    /// Calls failed.
    pub failed: u64,
    /// Sum of answered calls' latencies.
    pub latency_sum: Duration,
}

/// Counters of a gateway.
#[derive(Clone, Debug, Default)]
pub struct GatewayStats {
    /// Calls made.
    pub calls: u64,
    /// Calls answered (cassette included).
    pub answered: u64,
    /// Calls failed.
    pub failed: u64,
    /// Calls answered from the cassette.
    pub from_cassette: u64,
    /// Backend attempts.
    pub attempts: u64,
    /// Attempt failures by label (`rate_limited`, `server`, `timeout`...).
    pub attempt_failures: BTreeMap<&'static str, u64>,
    /// Times the breaker opened.
    pub breaker_opens: u64,
    /// Prompt tokens of answered calls (cassette answers excluded).
    pub prompt_tokens: u64,
    /// Completion tokens of answered calls (cassette answers excluded).
    pub completion_tokens: u64,
    /// Cost (USD).
    pub cost_usd: f64,
    /// Per call kind.
    pub per_kind: BTreeMap<CallKind, KindStats>,
    /// Every failed call.
    pub failures: Vec<FailureRecord>,
}

// ---------------------------------------------------------------------------------------------
// Token bucket

#[derive(Debug)]
struct TokenBucket {
    capacity: f64,
    per_sec: f64,
    state: Mutex<(f64, Instant)>,
}

impl TokenBucket {
    /// A bucket refilling at `limit` per minute that holds 6 s worth (a tenth of the limit, at
    /// least 1): bursts stay small, so no 60 s window ever sees more than 1.1 × the limit.
    fn per_minute(limit: u32) -> Option<Self> {
        let capacity = (limit as f64 / 10.0).max(1.0);
        (limit > 0).then(|| Self {
            capacity,
            per_sec: limit as f64 / 60.0,
            state: Mutex::new((capacity, Instant::now())),
        })
    }

    fn lock(&self) -> MutexGuard<'_, (f64, Instant)> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Takes `n` tokens, waiting for them; `false` when they would come after the deadline.
    async fn acquire(&self, n: f64, deadline: Instant) -> bool {
        let n = n.min(self.capacity);
        loop {
            let wake = {
                let mut s = self.lock();
                let now = Instant::now();
                let elapsed = now.saturating_duration_since(s.1).as_secs_f64();
                s.0 = (s.0 + elapsed * self.per_sec).min(self.capacity);
                s.1 = now;
                if s.0 >= n {
                    s.0 -= n;
                    return true;
                }
                now + Duration::from_secs_f64((n - s.0) / self.per_sec)
            };
            if wake > deadline {
                return false;
            }
            tokio::time::sleep_until(wake).await;
        }
    }

    /// Corrects the bucket by the difference between the estimate and the real use.
    fn adjust(&self, extra: f64) {
        let mut s = self.lock();
        s.0 = (s.0 - extra).min(self.capacity);
    }
}

// ---------------------------------------------------------------------------------------------
// Breaker

#[derive(Debug)]
enum BreakerState {
    Closed { failures: u32 },
    Open { until: Instant },
    HalfOpen { probe_since: Option<Instant> },
}

#[derive(Debug)]
struct Breaker {
    threshold: u32,
    open_for: Duration,
    probe_timeout: Duration,
    state: BreakerState,
}

impl Breaker {
    /// `Ok(())` to go ahead, `Err(t)` to wait until `t`.
    fn check(&mut self, now: Instant) -> Result<(), Instant> {
        if self.threshold == 0 {
            return Ok(());
        }
        match self.state {
            BreakerState::Closed { .. } => Ok(()),
            BreakerState::Open { until } if now < until => Err(until),
            BreakerState::Open { .. } => {
                self.state = BreakerState::HalfOpen {
                    probe_since: Some(now),
                };
                Ok(())
            }
            BreakerState::HalfOpen { probe_since } => match probe_since {
                Some(t) if now < t + self.probe_timeout => {
                    Err(now + (self.open_for / 4).max(Duration::from_millis(50)))
                }
                _ => {
                    self.state = BreakerState::HalfOpen {
                        probe_since: Some(now),
                    };
                    Ok(())
                }
            },
        }
    }

    fn success(&mut self) {
        if !matches!(self.state, BreakerState::Closed { .. }) {
            metrics::gauge!("scope_vlm_breaker_open").set(0.0);
        }
        self.state = BreakerState::Closed { failures: 0 };
    }

    /// A health failure; returns whether the breaker opened now.
    fn failure(&mut self, now: Instant) -> bool {
        if self.threshold == 0 {
            return false;
        }
        match self.state {
            BreakerState::Closed { failures } if failures + 1 >= self.threshold => {
                self.state = BreakerState::Open {
                    until: now + self.open_for,
                };
                true
            }
            BreakerState::Closed { failures } => {
                self.state = BreakerState::Closed {
                    failures: failures + 1,
                };
                false
            }
            BreakerState::HalfOpen { .. } => {
                self.state = BreakerState::Open {
                    until: now + self.open_for,
                };
                true
            }
            BreakerState::Open { .. } => false,
        }
    }

    /// A failure that says nothing about health (429): a probe slot is freed.
    fn neutral(&mut self) {
        if let BreakerState::HalfOpen { .. } = self.state {
            self.state = BreakerState::HalfOpen { probe_since: None };
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Metrics

/// Counts a call in `scope_vlm_calls_in_flight` while it lives: dropped on every path out of
/// [`Gateway::call`] (answer, failure, or the caller dropping the future).
struct InFlight(&'static str);

impl InFlight {
    fn start(kind: &'static str) -> Self {
        metrics::gauge!("scope_vlm_calls_in_flight", "kind" => kind).increment(1.0);
        Self(kind)
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        metrics::gauge!("scope_vlm_calls_in_flight", "kind" => self.0).decrement(1.0);
    }
}

/// Emits the per-call metrics of a finished call.
fn record_call_metrics(kind: &'static str, res: &Result<GatewayAnswer, VlmError>) {
    let status = match res {
        Ok(a) if a.from_cassette => "cassette",
        Ok(_) => "ok",
        Err(_) => "failed",
    };
    metrics::counter!("scope_vlm_calls_total", "kind" => kind, "status" => status).increment(1);
    if let Ok(a) = res
        && !a.from_cassette
    {
        metrics::histogram!("scope_vlm_latency_seconds", "kind" => kind)
            .record(a.latency.as_secs_f64());
        let u = &a.response.usage;
        metrics::counter!("scope_vlm_tokens_total", "kind" => kind, "direction" => "input")
            .increment(u64::from(u.prompt_tokens));
        metrics::counter!("scope_vlm_tokens_total", "kind" => kind, "direction" => "output")
            .increment(u64::from(u.completion_tokens));
        metrics::gauge!("scope_vlm_cost_usd_total", "kind" => kind).increment(a.cost_usd);
    }
}

/// The `error.type` of a failed call (OpenTelemetry semantic conventions): the backend's
/// failure label, or what else ended the call.
fn error_type(e: &VlmError) -> &'static str {
    match e {
        VlmError::Backend { source, .. } => source.label(),
        VlmError::Deadline { .. } => "deadline",
        VlmError::CassetteMiss { .. } => "cassette_miss",
        VlmError::Cassette { .. } => "cassette",
        VlmError::Setup(_) => "setup",
    }
}

// ---------------------------------------------------------------------------------------------
// Cassette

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
    path: PathBuf,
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

// ---------------------------------------------------------------------------------------------
// Gateway

/// The process-wide VLM gateway.
#[derive(Debug)]
pub struct Gateway {
    backend: Arc<dyn VlmBackend>,
    cfg: GatewayConfig,
    prices: BTreeMap<String, ModelPrice>,
    sem: tokio::sync::Semaphore,
    rpm: Option<TokenBucket>,
    tpm: Option<TokenBucket>,
    breaker: Mutex<Breaker>,
    cassette: Option<Cassette>,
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

/// Why [`Gateway::call_parsed`] failed.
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

impl Gateway {
    /// A gateway over `backend` with the `[vlm]` settings (opens the cassette).
    ///
    /// # Errors
    /// [`VlmError::Cassette`] when the cassette cannot be opened.
    pub fn new(backend: Arc<dyn VlmBackend>, cfg: &VlmConfig) -> Result<Self, VlmError> {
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
            sem: tokio::sync::Semaphore::new(g.max_concurrent.max(1) as usize),
            rpm: TokenBucket::per_minute(g.requests_per_minute),
            tpm: TokenBucket::per_minute(g.tokens_per_minute),
            breaker: Mutex::new(Breaker {
                threshold: g.breaker_failures,
                open_for: Duration::from_secs_f32(g.breaker_open_s),
                probe_timeout: Duration::from_secs_f32(g.attempt_timeout_s),
                state: BreakerState::Closed { failures: 0 },
            }),
            cassette,
            stats: Mutex::new(GatewayStats::default()),
            jitter: Mutex::new(ChaCha8Rng::seed_from_u64(0x5c0e)),
            warned_price: AtomicBool::new(false),
        })
    }

    /// The gateway `[vlm]` describes: the in-process surrogate or the `openai` client.
    ///
    /// # Errors
    /// [`VlmError::Setup`] or [`VlmError::Cassette`].
    pub fn from_config(cfg: &VlmConfig) -> Result<Self, VlmError> {
        let backend: Arc<dyn VlmBackend> = match cfg.backend {
            scope_core::config::VlmBackendKind::Surrogate => {
                Arc::new(crate::surrogate::Surrogate::new(&cfg.surrogate))
            }
            scope_core::config::VlmBackendKind::Openai => {
                let enc = Arc::new(crate::encode::ImageEncoder::new(cfg));
                Arc::new(
                    crate::openai::OpenAiBackend::new(cfg, enc)
                        .map_err(|e| VlmError::Setup(e.to_string()))?,
                )
            }
        };
        Self::new(backend, cfg)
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

    fn lock_stats(&self) -> MutexGuard<'_, GatewayStats> {
        self.stats.lock().unwrap_or_else(|e| e.into_inner())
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

    fn cost(&self, model: &str, prompt: u32, completion: u32) -> f64 {
        match self
            .prices
            .get(model)
            .or_else(|| self.prices.get(self.backend.model()))
        {
            Some(p) => {
                prompt as f64 / 1e6 * p.input_usd_per_mtok
                    + completion as f64 / 1e6 * p.output_usd_per_mtok
            }
            None => {
                if !self.warned_price.swap(true, Ordering::Relaxed) {
                    tracing::warn!(
                        model,
                        "no price for this model in vlm.prices; its cost counts 0"
                    );
                }
                0.0
            }
        }
    }

    fn finish_err(&self, kind: CallKind, hash: RequestHash, e: VlmError) -> VlmError {
        let mut s = self.lock_stats();
        s.failed += 1;
        s.per_kind.entry(kind).or_default().failed += 1;
        s.failures.push(FailureRecord {
            hash,
            kind,
            error: e.to_string(),
        });
        tracing::warn!(kind = %kind, %hash, error = %e, "vlm call failed");
        e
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
            gen_ai.request.model = self.backend.model(),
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
            let Ok(Ok(permit)) = tokio::time::timeout_at(deadline, self.sem.acquire()).await else {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::BoxFuture;
    use crate::request::{Grounding, Part, Sampling, Usage};
    use crate::surrogate::Surrogate;
    use scope_core::config::NoiseProfileKind;
    use std::collections::{HashSet, VecDeque};
    use std::sync::atomic::AtomicUsize;

    /// A scripted backend: pops one outcome per attempt (then answers OK), after `delay`, and
    /// logs attempt instants and concurrency.
    #[derive(Debug, Default)]
    struct Scripted {
        script: Mutex<VecDeque<Result<(), BackendError>>>,
        delay: Duration,
        hang: bool,
        log: Mutex<Vec<Instant>>,
        inflight: AtomicUsize,
        max_inflight: AtomicUsize,
    }

    impl Scripted {
        fn with(script: Vec<Result<(), BackendError>>) -> Self {
            Self {
                script: Mutex::new(script.into()),
                ..Self::default()
            }
        }
        fn times(&self) -> Vec<Instant> {
            self.log.lock().unwrap().clone()
        }
    }

    impl VlmBackend for Scripted {
        fn model(&self) -> &str {
            "gpt-4o-2024-11-20"
        }
        fn call<'a>(
            &'a self,
            req: &'a VlmRequest,
        ) -> BoxFuture<'a, Result<VlmResponse, BackendError>> {
            Box::pin(async move {
                self.log.lock().unwrap().push(Instant::now());
                let n = self.inflight.fetch_add(1, Ordering::SeqCst) + 1;
                self.max_inflight.fetch_max(n, Ordering::SeqCst);
                if self.hang {
                    std::future::pending::<()>().await;
                }
                tokio::time::sleep(self.delay).await;
                self.inflight.fetch_sub(1, Ordering::SeqCst);
                let next = self.script.lock().unwrap().pop_front().unwrap_or(Ok(()));
                next.map(|()| VlmResponse {
                    text: format!("answer to {}", req.text_len()),
                    model: "gpt-4o-2024-11-20".into(),
                    usage: Usage {
                        prompt_tokens: 1000,
                        completion_tokens: 100,
                    },
                    finish_reason: Some("stop".into()),
                })
            })
        }
    }

    fn req(text: &str) -> VlmRequest {
        VlmRequest {
            kind: CallKind::Potential,
            parts: vec![Part::Text(text.into())],
            sampling: Sampling::default(),
            grounding: Grounding::default(),
        }
    }

    fn cfg(f: impl FnOnce(&mut GatewayConfig)) -> VlmConfig {
        let mut c = VlmConfig::default();
        c.gateway.backoff_jitter = 0.0;
        f(&mut c.gateway);
        c
    }

    fn server_err() -> Result<(), BackendError> {
        Err(BackendError::Server {
            status: 500,
            snippet: String::new(),
            url: "u".into(),
        })
    }

    fn gaps(t: &[Instant]) -> Vec<f64> {
        t.windows(2).map(|w| (w[1] - w[0]).as_secs_f64()).collect()
    }

    #[tokio::test(start_paused = true)]
    async fn backoff_doubles_from_the_base_and_caps() {
        let b = Arc::new(Scripted::with(vec![server_err(); 5]));
        let g = Gateway::new(
            b.clone(),
            &cfg(|g| {
                g.max_attempts = 6;
                g.backoff_max_s = 5.0;
                g.breaker_failures = 0;
            }),
        )
        .unwrap();
        let a = g.call(&req("x")).await.unwrap();
        assert_eq!(a.attempts, 6);
        let got = gaps(&b.times());
        let want = [0.5, 1.0, 2.0, 4.0, 5.0];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-3, "{got:?}");
        }
        // Jitter stays inside [b(1-j), b].
        let g = Gateway::new(b.clone(), &cfg(|g| g.backoff_jitter = 0.5)).unwrap();
        for attempt in 1..6 {
            let d = g.backoff(attempt).as_secs_f64();
            let full = (0.5 * 2f64.powi(attempt as i32 - 1)).min(30.0);
            assert!(d <= full + 1e-9 && d >= full * 0.5 - 1e-9, "{attempt}: {d}");
        }
    }

    #[tokio::test(start_paused = true)]
    async fn retry_after_is_obeyed_and_clamped() {
        let rl = |s: u64| {
            Err(BackendError::RateLimited {
                retry_after: Some(Duration::from_secs(s)),
                url: "u".into(),
            })
        };
        let b = Arc::new(Scripted::with(vec![rl(7), rl(500)]));
        let g = Gateway::new(b.clone(), &cfg(|g| g.retry_after_max_s = 60.0)).unwrap();
        g.call(&req("x")).await.unwrap();
        let got = gaps(&b.times());
        assert!(
            (got[0] - 7.0).abs() < 1e-3 && (got[1] - 60.0).abs() < 1e-3,
            "{got:?}"
        );
        assert_eq!(g.stats().attempt_failures.get("rate_limited"), Some(&2));
        assert_eq!(g.stats().breaker_opens, 0, "429s do not open the breaker");
    }

    #[tokio::test(start_paused = true)]
    async fn final_errors_are_not_retried() {
        let b = Arc::new(Scripted::with(vec![Err(BackendError::Unauthorized {
            url: "u".into(),
        })]));
        let g = Gateway::new(b.clone(), &cfg(|_| {})).unwrap();
        let e = g.call(&req("x")).await.unwrap_err();
        assert!(
            matches!(
                e,
                VlmError::Backend {
                    attempts: 1,
                    source: BackendError::Unauthorized { .. },
                    ..
                }
            ),
            "{e}"
        );
        assert_eq!(b.times().len(), 1);
        let s = g.stats();
        assert_eq!((s.failed, s.failures.len()), (1, 1));
        assert_eq!(s.failures[0].hash, req("x").hash());
    }

    #[tokio::test(start_paused = true)]
    async fn breaker_opens_blocks_then_half_opens_and_closes() {
        let b = Arc::new(Scripted::with(vec![
            server_err(),
            server_err(),
            server_err(),
        ]));
        let g = Gateway::new(
            b.clone(),
            &cfg(|g| {
                g.max_attempts = 1;
                g.breaker_failures = 3;
                g.breaker_open_s = 20.0;
            }),
        )
        .unwrap();
        let t0 = Instant::now();
        for i in 0..3 {
            assert!(g.call(&req(&format!("f{i}"))).await.is_err());
        }
        assert_eq!(g.stats().breaker_opens, 1);
        // Open: the next call does not reach the backend until 20 s have passed.
        let a = g.call(&req("probe")).await.unwrap();
        let times = b.times();
        assert_eq!(times.len(), 4);
        assert!(
            times[3] - t0 >= Duration::from_secs(20),
            "{:?}",
            times[3] - t0
        );
        assert_eq!(a.attempts, 1);
        // Closed again: the next call goes straight through.
        let before = Instant::now();
        g.call(&req("after")).await.unwrap();
        assert_eq!(b.times()[4], before);
        // A failed probe re-opens it.
        b.script
            .lock()
            .unwrap()
            .extend([server_err(), server_err(), server_err(), server_err()]);
        for i in 0..3 {
            let _ = g.call(&req(&format!("g{i}"))).await;
        }
        assert_eq!(g.stats().breaker_opens, 2);
        let _ = g.call(&req("probe2")).await;
        assert_eq!(g.stats().breaker_opens, 3);
    }

    #[tokio::test(start_paused = true)]
    async fn deadline_bounds_a_hanging_backend() {
        let b = Arc::new(Scripted {
            hang: true,
            ..Scripted::default()
        });
        let g = Gateway::new(
            b.clone(),
            &cfg(|g| {
                g.attempt_timeout_s = 10.0;
                g.call_deadline_s = 25.0;
                g.max_attempts = 10;
                g.breaker_failures = 0;
            }),
        )
        .unwrap();
        let t0 = Instant::now();
        let e = g.call(&req("x")).await.unwrap_err();
        assert!(matches!(e, VlmError::Deadline { .. }), "{e}");
        let el = t0.elapsed();
        assert!(
            el <= Duration::from_secs(25) && el >= Duration::from_secs(20),
            "{el:?}"
        );
        assert_eq!(g.stats().attempt_failures.get("timeout"), Some(&3));
    }

    #[tokio::test(start_paused = true)]
    async fn concurrency_limit_and_request_bucket_are_respected() {
        let b = Arc::new(Scripted {
            delay: Duration::from_millis(100),
            ..Scripted::default()
        });
        let g = Arc::new(
            Gateway::new(
                b.clone(),
                &cfg(|g| {
                    g.max_concurrent = 4;
                    g.requests_per_minute = 60;
                }),
            )
            .unwrap(),
        );
        let t0 = Instant::now();
        let hs: Vec<_> = (0..100)
            .map(|i| {
                let g = g.clone();
                tokio::spawn(async move { g.call(&req(&format!("c{i}"))).await })
            })
            .collect();
        for h in hs {
            h.await.unwrap().unwrap();
        }
        assert_eq!(b.max_inflight.load(Ordering::SeqCst), 4);
        // 6 at once (a full bucket), then one per second.
        let el = t0.elapsed().as_secs_f64();
        assert!((93.0..96.0).contains(&el), "{el}");
        let times = b.times();
        for (i, t) in times.iter().enumerate() {
            let in_window = times
                .iter()
                .filter(|u| **u >= *t && **u < *t + Duration::from_secs(60))
                .count();
            assert!(in_window <= 66, "window from call {i}: {in_window}");
        }
    }

    #[tokio::test(start_paused = true)]
    async fn token_bucket_paces_by_estimated_tokens_and_costs_are_accounted() {
        let b = Arc::new(Scripted::default());
        // Each request estimates ~250 tokens (1000 chars); the real use is 1100.
        let g = Gateway::new(b.clone(), &cfg(|g| g.tokens_per_minute = 6000)).unwrap();
        let t0 = Instant::now();
        for i in 0..10 {
            g.call(&req(&format!("{i:01000}"))).await.unwrap();
        }
        // 9 × 1100 + 250 tokens before the last call, 600 in the bucket, 100 per second.
        assert!(
            t0.elapsed() >= Duration::from_secs(90),
            "{:?}",
            t0.elapsed()
        );
        assert!(
            t0.elapsed() <= Duration::from_secs(100),
            "{:?}",
            t0.elapsed()
        );
        let s = g.stats();
        assert_eq!((s.prompt_tokens, s.completion_tokens), (10_000, 1_000));
        // gpt-4o-2024-11-20: 2.5 / 10 USD per million.
        assert!(
            (s.cost_usd - (0.01 * 2.5 + 0.001 * 10.0)).abs() < 1e-9,
            "{}",
            s.cost_usd
        );
    }

    #[tokio::test(start_paused = true)]
    async fn cassette_records_once_and_replays_without_the_backend() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/cassette.jsonl");
        let path_s = path.display().to_string();
        let b = Arc::new(Scripted::default());
        let g = Gateway::new(
            b.clone(),
            &cfg(|g| {
                g.cassette = CassetteMode::Record;
                g.cassette_path = path_s.clone();
            }),
        )
        .unwrap();
        let a1 = g.call(&req("one")).await.unwrap();
        g.call(&req("one")).await.unwrap();
        g.call(&req("two")).await.unwrap();
        assert_eq!(b.times().len(), 3, "record mode always calls");
        assert_eq!(std::fs::read_to_string(&path).unwrap().lines().count(), 2);

        let r = Gateway::new(
            Arc::new(Scripted::default()),
            &cfg(|g| {
                g.cassette = CassetteMode::Replay;
                g.cassette_path = path_s.clone();
            }),
        )
        .unwrap();
        let back = r.call(&req("one")).await.unwrap();
        assert!(back.from_cassette);
        assert_eq!(back.response, a1.response);
        let e = r.call(&req("three")).await.unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, VlmError::CassetteMiss { .. }));
        assert!(
            msg.contains(&req("three").hash().to_string()) && msg.contains("potential"),
            "{msg}"
        );

        // record-or-replay: hits from the file, misses go to the backend and are appended.
        let b3 = Arc::new(Scripted::default());
        let rr = Gateway::new(
            b3.clone(),
            &cfg(|g| {
                g.cassette = CassetteMode::RecordOrReplay;
                g.cassette_path = path_s.clone();
            }),
        )
        .unwrap();
        assert!(rr.call(&req("two")).await.unwrap().from_cassette);
        assert!(!rr.call(&req("three")).await.unwrap().from_cassette);
        assert_eq!(b3.times().len(), 1);
        // A torn last line (a crash mid-write) is skipped.
        std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap()
            .write_all(b"{\"hash\":\"ab")
            .unwrap();
        assert_eq!(Cassette::open(&path, false).unwrap().len(), 3);
        // Replay of a missing file is an error naming it.
        let e = Cassette::open(&dir.path().join("nope.jsonl"), false).unwrap_err();
        assert!(e.to_string().contains("nope.jsonl"));
    }

    #[tokio::test(start_paused = true)]
    async fn call_parsed_reasks_with_the_corrective_note() {
        let mut c = VlmConfig::default();
        c.surrogate.profile = NoiseProfileKind::Oracle;
        let g = Gateway::new(Arc::new(Surrogate::new(&c.surrogate)), &c).unwrap();
        let seen = Mutex::new(Vec::new());
        let r = g
            .call_parsed(req("x"), 3, |t| {
                seen.lock().unwrap().push(t.to_owned());
                if seen.lock().unwrap().len() < 2 {
                    Err(ParseError {
                        message: "m".into(),
                        note: "say Frontier".into(),
                    })
                } else {
                    Ok(t.len())
                }
            })
            .await
            .unwrap();
        assert_eq!(r.asks, 2);
        let e = g
            .call_parsed(req("y"), 2, |_| {
                Err::<(), _>(ParseError {
                    message: "bad".into(),
                    note: "n".into(),
                })
            })
            .await
            .unwrap_err();
        assert!(matches!(e, AskError::Unparseable { asks: 2, .. }), "{e}");
    }

    /// 10 000 calls through the surrogate with 20% injected faults: every call ends answered or
    /// recorded failed, and the cassette holds each answered request exactly once.
    #[tokio::test(start_paused = true)]
    async fn ten_thousand_calls_under_twenty_percent_faults_lose_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.jsonl");
        let mut c = VlmConfig::default();
        c.surrogate.time_scale = 0.1;
        c.surrogate.faults.rate_429 = 0.05;
        c.surrogate.faults.retry_after_s = 1.0;
        c.surrogate.faults.rate_500 = 0.05;
        c.surrogate.faults.rate_timeout = 0.05;
        c.surrogate.faults.rate_truncated = 0.05;
        c.gateway.max_concurrent = 256;
        c.gateway.max_attempts = 3;
        c.gateway.attempt_timeout_s = 5.0;
        c.gateway.breaker_failures = 0;
        c.gateway.cassette = CassetteMode::Record;
        c.gateway.cassette_path = path.display().to_string();
        let g = Arc::new(Gateway::new(Arc::new(Surrogate::new(&c.surrogate)), &c).unwrap());
        let n = 10_000;
        let hs: Vec<_> = (0..n)
            .map(|i| {
                let g = g.clone();
                // 1% of requests are exact duplicates of another one.
                let text = if i % 100 == 99 {
                    format!("call {}", i - 1)
                } else {
                    format!("call {i}")
                };
                tokio::spawn(async move {
                    let r = req(&text);
                    (r.hash(), g.call(&r).await)
                })
            })
            .collect();
        let (mut ok, mut failed) = (HashSet::new(), 0u64);
        let mut answered = 0u64;
        for h in hs {
            let (hash, res) = h.await.unwrap();
            match res {
                Ok(a) => {
                    assert_eq!(a.hash, hash);
                    answered += 1;
                    ok.insert(hash);
                }
                Err(_) => failed += 1,
            }
        }
        let s = g.stats();
        assert_eq!(answered + failed, n as u64);
        assert_eq!(
            (s.calls, s.answered, s.failed),
            (n as u64, answered, failed)
        );
        assert_eq!(s.failures.len() as u64, failed);
        assert!(failed > 0 && failed < 300, "failed {failed}");
        assert!(
            s.attempt_failures.values().sum::<u64>() > 1500,
            "{:?}",
            s.attempt_failures
        );
        let text = std::fs::read_to_string(&path).unwrap();
        let hashes: Vec<&str> = text
            .lines()
            .map(|l| {
                let v: serde_json::Value = serde_json::from_str(l).unwrap();
                let h = v["hash"].as_str().unwrap().to_owned();
                &l[l.find(&h).unwrap()..l.find(&h).unwrap() + 64]
            })
            .collect();
        let unique: HashSet<&str> = hashes.iter().copied().collect();
        assert_eq!(unique.len(), hashes.len(), "duplicated cassette entries");
        assert_eq!(unique.len(), ok.len());
        for h in &ok {
            assert!(unique.contains(h.to_string().as_str()));
        }
    }
}
