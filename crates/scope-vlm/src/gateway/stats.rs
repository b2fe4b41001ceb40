//! The gateway's counters ([`GatewayStats`], [`KindStats`], the [`FailureRecord`] ledger), their
//! accounting (cost from the price table, failures) and the per-call metrics.

use super::{Gateway, GatewayAnswer, VlmError};
use crate::request::{CallKind, RequestHash};
use std::collections::BTreeMap;
use std::sync::MutexGuard;
use std::sync::atomic::Ordering;
use std::time::Duration;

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

/// Counts a call in `scope_vlm_calls_in_flight` while it lives: dropped on every path out of
/// [`Gateway::call`] (answer, failure, or the caller dropping the future).
pub(super) struct InFlight(&'static str);

impl InFlight {
    pub(super) fn start(kind: &'static str) -> Self {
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
pub(super) fn record_call_metrics(kind: &'static str, res: &Result<GatewayAnswer, VlmError>) {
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
pub(super) fn error_type(e: &VlmError) -> &'static str {
    match e {
        VlmError::Backend { source, .. } => source.label(),
        VlmError::Deadline { .. } => "deadline",
        VlmError::CassetteMiss { .. } => "cassette_miss",
        VlmError::Cassette { .. } => "cassette",
        VlmError::Setup(_) => "setup",
    }
}

impl Gateway {
    pub(super) fn lock_stats(&self) -> MutexGuard<'_, GatewayStats> {
        self.stats.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub(super) fn cost(&self, model: &str, prompt: u32, completion: u32) -> f64 {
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

    pub(super) fn finish_err(&self, kind: CallKind, hash: RequestHash, e: VlmError) -> VlmError {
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
}
