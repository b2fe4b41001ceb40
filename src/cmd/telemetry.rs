//! Telemetry set-up (DESIGN.md "Observability"): the `tracing` subscriber of the process and the
//! Prometheus recorder.
//!
//! [`init`] installs one registry with up to three layers, each with its own filter:
//! - stderr (`fmt`), warn by default, info with `-v`, debug with `-vv`, `RUST_LOG` overrides;
//! - a Chrome trace (`--trace-chrome FILE`, async style: each span is a `b`/`e` pair from its
//!   creation to its close, grouped by its root span; open it in Perfetto);
//! - OTLP over HTTP/protobuf when `telemetry.otlp_endpoint` is set (batched on the SDK's own
//!   thread, so a dead collector costs nothing while running).
//!
//! The trace layers record the info-level spans and events of our crates whatever the stderr
//! verbosity. [`init`] returns a [`TelemetryGuard`] that `main` keeps to its end: dropping it
//! finishes the Chrome JSON and shuts OTLP down within `telemetry.otlp_shutdown_timeout_ms`.
//!
//! [`install_prometheus`] installs the global `metrics` recorder (explicit buckets for every
//! `*_seconds` histogram, no HTTP listener) for the daemon to render at `/metrics`;
//! [`METRIC_NAMES`] lists every metric the workspace emits.

use super::{CmdResult, bad_input};
use anyhow::Context as _;
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};
use opentelemetry::trace::TracerProvider as _;
use opentelemetry_otlp::WithExportConfig as _;
use opentelemetry_sdk::trace::SdkTracerProvider;
use scope_core::config::{TelemetryConfig, load_layers};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Duration;
use tracing::level_filters::LevelFilter;
use tracing_subscriber::filter::{EnvFilter, Targets};
use tracing_subscriber::prelude::*;
use tracing_subscriber::{Layer, Registry};

/// Every metric the workspace emits (scope-vlm's gateway, scope-runtime's driver, and the
/// scheduler / daemon gauges), the names the Grafana dashboard (config/grafana/scope.json) may
/// use. Histograms are listed by their base name (`_bucket`, `_sum`, `_count` are added by the
/// exporter).
#[cfg_attr(not(test), allow(dead_code))] // the list the Grafana dashboard test checks against
pub const METRIC_NAMES: &[&str] = &[
    "scope_vlm_calls_in_flight",
    "scope_vlm_calls_total",
    "scope_vlm_latency_seconds",
    "scope_vlm_tokens_total",
    "scope_vlm_cost_usd_total",
    "scope_vlm_retries_total",
    "scope_vlm_breaker_open",
    "scope_vlm_breaker_opened_total",
    "scope_steps_total",
    "scope_subtasks_total",
    "scope_episodes_running",
    "scope_episodes_finished_total",
    "scope_episodes_failed_total",
    "scope_run_queue_depth",
];

/// The crates whose spans the trace layers record.
const OUR_CRATES: &[&str] = &[
    "scope",
    "scope_core",
    "scope_sim",
    "scope_vlm",
    "scope_map",
    "scope_agent",
    "scope_runtime",
    "scope_eval",
    "scope_serve",
    "scope_cluster",
    "scope_habitat",
];

/// Keeps the exporters alive; dropping it flushes them (see the module doc).
#[derive(Default)]
pub struct TelemetryGuard {
    chrome: Option<tracing_chrome::FlushGuard>,
    otlp: Option<(SdkTracerProvider, Duration)>,
}

impl std::fmt::Debug for TelemetryGuard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TelemetryGuard")
            .field("chrome", &self.chrome.is_some())
            .field("otlp", &self.otlp.is_some())
            .finish()
    }
}

impl Drop for TelemetryGuard {
    fn drop(&mut self) {
        // Writes the closing bracket of the Chrome JSON and joins its writer thread.
        drop(self.chrome.take());
        if let Some((provider, timeout)) = self.otlp.take()
            && let Err(e) = provider.shutdown_with_timeout(timeout)
        {
            tracing::debug!(error = %e, "OTLP exporter did not shut down cleanly");
        }
    }
}

/// Only the `[telemetry]` section of the layered config: it is resolved before any command
/// runs (other sections are left to the command, which reports their errors).
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(default)]
struct TelemetryOnly {
    telemetry: TelemetryConfig,
}

/// Resolves `[telemetry]` from defaults ← `file` ← `sets`.
///
/// # Errors
/// Bad input (exit 2) naming the key, as for the whole configuration.
pub fn load(file: Option<&Path>, sets: &[String]) -> CmdResult<TelemetryConfig> {
    let cfg = load_layers::<TelemetryOnly>(file, sets)
        .and_then(|t| t.telemetry.validate().map(|()| t.telemetry))
        .map_err(|e| bad_input(anyhow::Error::new(e).context("invalid configuration")))?;
    Ok(cfg)
}

fn our_spans() -> Targets {
    Targets::new().with_targets(OUR_CRATES.iter().map(|c| (*c, LevelFilter::INFO)))
}

/// Installs the process's subscriber: stderr by `verbose` / `RUST_LOG`, plus a Chrome trace
/// into `chrome` when given, plus OTLP when `cfg.otlp_endpoint` is set.
///
/// # Errors
/// Bad input (exit 2) when the Chrome trace file cannot be created.
pub fn init(
    verbose: u8,
    chrome: Option<&Path>,
    cfg: &TelemetryConfig,
) -> CmdResult<TelemetryGuard> {
    let default = match verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    let env = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    let mut layers: Vec<Box<dyn Layer<Registry> + Send + Sync>> = vec![
        tracing_subscriber::fmt::layer()
            .with_writer(std::io::stderr)
            .with_filter(env)
            .boxed(),
    ];
    let mut guard = TelemetryGuard::default();
    if let Some(path) = chrome {
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot create the Chrome trace file {}", path.display()))
            .map_err(bad_input)?;
        let (layer, flush) = tracing_chrome::ChromeLayerBuilder::new()
            .writer(std::io::BufWriter::new(file))
            .trace_style(tracing_chrome::TraceStyle::Async)
            .include_args(true)
            .build();
        layers.push(layer.with_filter(our_spans()).boxed());
        guard.chrome = Some(flush);
    }
    let mut otlp_error = None;
    if !cfg.otlp_endpoint.is_empty() {
        match otlp_provider(cfg) {
            Ok(provider) => {
                let tracer = provider.tracer("scope");
                layers.push(
                    tracing_opentelemetry::layer()
                        .with_tracer(tracer)
                        .with_filter(our_spans())
                        .boxed(),
                );
                let timeout = Duration::from_millis(cfg.otlp_shutdown_timeout_ms);
                guard.otlp = Some((provider, timeout));
            }
            Err(e) => otlp_error = Some(e),
        }
    }
    let _ = tracing_subscriber::registry().with(layers).try_init();
    if let Some(e) = otlp_error {
        // Telemetry never fails a run: go on without the OTLP export.
        tracing::warn!(endpoint = %cfg.otlp_endpoint, error = %format!("{e:#}"), "OTLP export is off");
    }
    Ok(guard)
}

/// The OTLP trace pipeline: HTTP/protobuf exporter with a blocking client, batched.
fn otlp_provider(cfg: &TelemetryConfig) -> anyhow::Result<SdkTracerProvider> {
    // reqwest is built without a default TLS provider; install ring for https endpoints (a
    // second install is refused and harmless).
    #[allow(deprecated)] // ring has no post-quantum key exchange; it needs no C toolchain
    let _ = rustls::crypto::ring::default_provider().install_default();
    let exporter = opentelemetry_otlp::SpanExporter::builder()
        .with_http()
        .with_endpoint(cfg.otlp_endpoint.clone())
        .build()
        .context("cannot build the OTLP exporter")?;
    let resource = opentelemetry_sdk::Resource::builder()
        .with_service_name(cfg.service_name.clone())
        .build();
    Ok(SdkTracerProvider::builder()
        .with_batch_exporter(exporter)
        .with_resource(resource)
        .build())
}

/// Installs the global Prometheus recorder with `cfg.latency_buckets_s` as the buckets of every
/// `*_seconds` histogram, without an HTTP listener: the caller serves `handle.render()`.
///
/// # Errors
/// When the buckets are empty or a global recorder is already installed.
pub fn install_prometheus(cfg: &TelemetryConfig) -> anyhow::Result<PrometheusHandle> {
    PrometheusBuilder::new()
        .set_buckets_for_metric(
            Matcher::Suffix("_seconds".to_owned()),
            &cfg.latency_buckets_s,
        )
        .context("invalid telemetry.latency_buckets_s")?
        .install_recorder()
        .context("cannot install the Prometheus recorder")
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use std::collections::BTreeSet;

    #[test]
    fn prometheus_histograms_have_the_configured_buckets() {
        let cfg = TelemetryConfig::default();
        let handle = install_prometheus(&cfg).unwrap();
        metrics::histogram!("scope_vlm_latency_seconds", "kind" => "potential").record(0.3);
        let text = handle.render();
        // `scope_vlm_latency_seconds_bucket{kind="potential",le="0.25"} 0`
        let buckets: Vec<(String, u64)> = text
            .lines()
            .filter(|l| l.starts_with("scope_vlm_latency_seconds_bucket{"))
            .map(|l| {
                let le = l.split("le=\"").nth(1).unwrap().split('"').next().unwrap();
                let n = l.rsplit(' ').next().unwrap().parse().unwrap();
                (le.to_owned(), n)
            })
            .collect();
        let bounds: Vec<f64> = buckets
            .iter()
            .filter(|(le, _)| le != "+Inf")
            .map(|(le, _)| le.parse().unwrap())
            .collect();
        assert_eq!(bounds, cfg.latency_buckets_s, "{text}");
        let counts: Vec<u64> = buckets.iter().map(|(_, n)| *n).collect();
        assert_eq!(counts, [0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1], "{text}");
    }

    #[test]
    fn grafana_dashboard_is_valid_and_uses_known_metrics() {
        let text = include_str!("../../config/grafana/scope.json");
        let v: serde_json::Value = serde_json::from_str(text).unwrap();
        assert!(v["schemaVersion"].as_u64().unwrap() >= 36);
        let panels = v["panels"].as_array().unwrap();
        assert!(panels.len() >= 10, "{} panels", panels.len());
        let mut used = BTreeSet::new();
        for p in panels {
            assert_eq!(p["datasource"]["uid"], "${DS_PROMETHEUS}", "{}", p["title"]);
            for t in p["targets"].as_array().unwrap() {
                let expr = t["expr"].as_str().unwrap();
                let mut rest = expr;
                while let Some(i) = rest.find("scope_") {
                    let tail = &rest[i..];
                    let end = tail
                        .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                        .unwrap_or(tail.len());
                    used.insert(tail[..end].to_owned());
                    rest = &tail[end..];
                }
            }
        }
        assert!(!used.is_empty());
        for name in &used {
            let base = ["_bucket", "_sum", "_count"]
                .iter()
                .find_map(|s| name.strip_suffix(s))
                .filter(|b| b.ends_with("_seconds"))
                .unwrap_or(name);
            assert!(
                METRIC_NAMES.contains(&base),
                "the dashboard uses `{name}`, which nothing emits"
            );
        }
    }
}
