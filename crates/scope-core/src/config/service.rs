//! The sections around a run: evaluation metrics (`[eval]`), the evaluation daemon
//! (`[daemon]`) and the tracing and metrics exporters (`[telemetry]`).

use super::{ConfigError, check, seconds};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The default `eval.variants_dir` (tolerated when missing).
pub const DEFAULT_VARIANTS_DIR: &str = "config/variants";

/// Evaluation metrics (crate `scope-eval`, METHOD.md §10).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Equal-width confidence bins over [0, 100] % for the expected calibration error and the
    /// reliability diagram (METHOD.md §10: 10).
    pub success_bins: usize,
    /// Asks per answer-judge or blind-answer call of A-EQA scoring, counting re-asks after an
    /// unusable answer (at least 1).
    pub judge_max_asks: u32,
    /// A run whose VLM calls fail for good (after the gateway's retries) at more than this
    /// fraction of its calls, once it has made `min_calls_for_failure_ratio` calls, stops as
    /// failed: a broken endpoint must not pass for a weak agent. In (0, 1]; 1 turns it off.
    pub max_failed_call_ratio: f64,
    /// Calls a run makes before `max_failed_call_ratio` is judged (at least 1).
    pub min_calls_for_failure_ratio: u64,
    /// A run stops as failed when the VLM gateway's circuit breaker stays open (or half-open,
    /// with no call succeeding) for longer than this (seconds; > 0).
    pub max_breaker_open_s: f64,
    /// A directory of variant files (`NAME.toml`, read at run time over the built-in ones of
    /// `config/variants/`); a relative path is taken from the working directory. Empty: the
    /// built-in variants only. The default `config/variants` may be missing (then: built-ins);
    /// any other directory must exist. The operator's setting: a run cannot change it.
    pub variants_dir: String,
    /// The A-EQA answer judge (`[eval.judge]`).
    pub judge: JudgeConfig,
}

/// The answer judge of A-EQA (METHOD.md §10, §14).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct JudgeConfig {
    /// The model the judge asks (the reference judge: `gpt-4-1106-preview`); empty: the
    /// navigation model of `[vlm]`. Sent only by the `openai` backend. The operator's setting: a
    /// run cannot change which model the operator's key pays for.
    pub model: String,
}

impl Default for JudgeConfig {
    fn default() -> Self {
        Self {
            model: "gpt-4-1106-preview".to_owned(),
        }
    }
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            success_bins: 10,
            judge_max_asks: 3,
            max_failed_call_ratio: 0.5,
            min_calls_for_failure_ratio: 20,
            max_breaker_open_s: 300.0,
            variants_dir: DEFAULT_VARIANTS_DIR.to_owned(),
            judge: JudgeConfig::default(),
        }
    }
}

impl EvalConfig {
    /// Checks the evaluation settings.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check(
            "eval.success_bins",
            self.success_bins,
            (1..=1000).contains(&self.success_bins),
            "must be in 1..=1000",
        )?;
        check(
            "eval.judge_max_asks",
            self.judge_max_asks,
            (1..=20).contains(&self.judge_max_asks),
            "must be in 1..=20",
        )?;
        check(
            "eval.max_failed_call_ratio",
            self.max_failed_call_ratio,
            self.max_failed_call_ratio > 0.0 && self.max_failed_call_ratio <= 1.0,
            "must be in (0, 1]",
        )?;
        check(
            "eval.min_calls_for_failure_ratio",
            self.min_calls_for_failure_ratio,
            self.min_calls_for_failure_ratio >= 1,
            "must be at least 1",
        )?;
        seconds("eval.max_breaker_open_s", self.max_breaker_open_s, false)
    }
}

/// The evaluation daemon (`scope serve`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DaemonConfig {
    /// Address the HTTP API and dashboard listen on (`host:port`; port 0 picks a free one).
    /// Anything but a loopback address requires a bearer token (see `token_env`).
    pub bind: String,
    /// The SQLite result store the daemon's runs live in.
    pub db: PathBuf,
    /// Name of the environment variable holding the bearer token. Required (non-empty) when
    /// `bind` is not loopback; when set it is checked on every request except `/healthz`.
    pub token_env: String,
    /// Largest accepted request body (bytes).
    pub max_body_bytes: usize,
    /// Runs executing at once; further submitted runs wait in the queue.
    pub max_running_runs: u32,
    /// Largest number of episodes one submitted run may ask for.
    pub max_episodes_per_run: u32,
    /// Largest number of seeds one submission may ask for.
    pub max_seeds: u32,
    /// On SIGTERM/SIGINT: how long in-flight episodes may take to finish and be recorded before
    /// the daemon exits anyway (seconds; episodes cut off are redone on restart).
    pub drain_timeout_s: f64,
    /// Events buffered per live-event (SSE) subscriber before a slow one misses some.
    pub event_buffer: usize,
    /// Pixels per map cell of the live map images.
    pub map_px_per_cell: u32,
    /// Recent errors kept for the dashboard.
    pub recent_errors: usize,
    /// The directory a submission's `dataset` is looked up in (a relative path below it; a
    /// client never names a path outside it). Empty: submissions cannot name datasets.
    pub datasets_dir: PathBuf,
}

impl Default for DaemonConfig {
    fn default() -> Self {
        Self {
            bind: "127.0.0.1:8642".to_owned(),
            db: PathBuf::from("results/daemon.db"),
            token_env: "SCOPE_DAEMON_TOKEN".to_owned(),
            max_body_bytes: 64 * 1024,
            max_running_runs: 2,
            max_episodes_per_run: 10_000,
            max_seeds: 50,
            drain_timeout_s: 120.0,
            event_buffer: 1024,
            map_px_per_cell: 2,
            recent_errors: 50,
            datasets_dir: PathBuf::new(),
        }
    }
}

impl DaemonConfig {
    /// Checks the daemon settings.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check(
            "daemon.bind",
            &self.bind,
            self.bind.parse::<std::net::SocketAddr>().is_ok(),
            "must be an `ip:port` socket address",
        )?;
        check(
            "daemon.max_body_bytes",
            self.max_body_bytes,
            (1024..=64 << 20).contains(&self.max_body_bytes),
            "must be in 1024..=67108864",
        )?;
        check(
            "daemon.max_running_runs",
            self.max_running_runs,
            self.max_running_runs >= 1,
            "must be at least 1",
        )?;
        check(
            "daemon.max_episodes_per_run",
            self.max_episodes_per_run,
            self.max_episodes_per_run >= 1,
            "must be at least 1",
        )?;
        check(
            "daemon.max_seeds",
            self.max_seeds,
            self.max_seeds >= 1,
            "must be at least 1",
        )?;
        seconds("daemon.drain_timeout_s", self.drain_timeout_s, true)?;
        check(
            "daemon.event_buffer",
            self.event_buffer,
            (16..=1 << 20).contains(&self.event_buffer),
            "must be in 16..=1048576",
        )?;
        check(
            "daemon.map_px_per_cell",
            self.map_px_per_cell,
            (1..=16).contains(&self.map_px_per_cell),
            "must be in 1..=16",
        )
    }
}

/// Tracing and metrics exporters (DESIGN.md "Observability"). The stderr log and the Chrome
/// trace are chosen on the command line (`-v`, `--trace-chrome FILE`); this section configures
/// what outlives a run: the OTLP trace export and the Prometheus histograms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TelemetryConfig {
    /// OTLP/HTTP (protobuf) traces endpoint, e.g. `http://127.0.0.1:4318/v1/traces`; empty
    /// turns OTLP export off. An unreachable collector never fails or slows a run.
    pub otlp_endpoint: String,
    /// The `service.name` resource attribute of exported traces.
    pub service_name: String,
    /// Longest wait at exit for the OTLP exporter to flush and shut down (milliseconds); what a
    /// dead collector costs.
    pub otlp_shutdown_timeout_ms: u64,
    /// Bucket upper bounds of every `*_seconds` Prometheus histogram (seconds, strictly
    /// increasing).
    pub latency_buckets_s: Vec<f64>,
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        Self {
            otlp_endpoint: String::new(),
            service_name: "scope".into(),
            otlp_shutdown_timeout_ms: 500,
            latency_buckets_s: vec![0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0],
        }
    }
}

impl TelemetryConfig {
    /// Checks the exporter settings.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let e = &self.otlp_endpoint;
        check(
            "telemetry.otlp_endpoint",
            format!("{e:?}"),
            e.is_empty() || e.starts_with("http://") || e.starts_with("https://"),
            "must be empty (off) or an http:// or https:// URL",
        )?;
        check(
            "telemetry.service_name",
            format!("{:?}", self.service_name),
            !self.service_name.trim().is_empty(),
            "must not be empty",
        )?;
        check(
            "telemetry.otlp_shutdown_timeout_ms",
            self.otlp_shutdown_timeout_ms,
            (1..=60_000).contains(&self.otlp_shutdown_timeout_ms),
            "must be in 1..=60000",
        )?;
        let b = &self.latency_buckets_s;
        check(
            "telemetry.latency_buckets_s",
            format!("{b:?}"),
            !b.is_empty()
                && b.iter().all(|v| v.is_finite() && *v > 0.0)
                && b.windows(2).all(|w| w[0] < w[1]),
            "must be a non-empty list of positive, finite, strictly increasing numbers",
        )
    }
}
