//! The run's VLM health guard: failures that cannot pass for results.
//!
//! A run pointed at a broken endpoint would otherwise "finish" in seconds with every decision
//! failed and print a success rate that looks like a weak agent. The guard counts the run's own
//! VLM calls as they come back (it sits between the episode drivers and the run's progress sink)
//! and stops the run, as failed, when
//!
//! - more than `eval.max_failed_call_ratio` of its calls failed for good, once it has made
//!   `eval.min_calls_for_failure_ratio` calls, or
//! - the gateway's circuit breaker has stayed open (no call succeeding) for longer than
//!   `eval.max_breaker_open_s`.
//!
//! The reason names the endpoint and the first error of the run. The scheduler then aborts the
//! run ([`crate::scheduler::StopLevel::Abort`]): episodes already recorded stay recorded, running
//! ones are dropped unrecorded (a resume would redo them).

use crate::driver::{Progress, ProgressEvent};
use crate::scheduler::{RunControl, StopLevel};
use scope_core::config::{CassetteMode, EvalConfig, VlmBackendKind, VlmConfig};
use scope_vlm::Gateway;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};

/// How a run's VLM endpoint is named in messages: the OpenAI-compatible base URL and model, the
/// cassette file, or the in-process surrogate.
pub fn endpoint_name(vlm: &VlmConfig) -> String {
    if vlm.gateway.cassette == CassetteMode::Replay {
        return format!("the cassette {}", vlm.gateway.cassette_path);
    }
    match vlm.backend {
        VlmBackendKind::Openai => {
            format!("{} (model {})", vlm.openai.base_url, vlm.openai.model)
        }
        VlmBackendKind::Surrogate => {
            format!(
                "the in-process surrogate VLM (model {})",
                vlm.surrogate.model
            )
        }
    }
}

/// The guard of one run (module docs). It forwards every event to the run's own sink.
#[derive(Debug)]
pub struct HealthGuard {
    inner: Arc<dyn Progress>,
    gateway: Arc<Gateway>,
    control: RunControl,
    endpoint: String,
    max_ratio: f64,
    min_calls: u64,
    max_breaker_open_s: f64,
    /// The gateway's failure count when the run started: the run's first failure is the next.
    failures_before: usize,
    calls: AtomicU64,
    failed: AtomicU64,
    tripped: OnceLock<String>,
}

impl HealthGuard {
    /// A guard for a run that starts now, forwarding to `inner` and stopping the run through
    /// `control`.
    pub fn new(
        inner: Arc<dyn Progress>,
        gateway: Arc<Gateway>,
        control: RunControl,
        vlm: &VlmConfig,
        eval: &EvalConfig,
    ) -> Self {
        let failures_before = gateway.failure_count();
        Self {
            inner,
            gateway,
            control,
            endpoint: endpoint_name(vlm),
            max_ratio: eval.max_failed_call_ratio,
            min_calls: eval.min_calls_for_failure_ratio,
            max_breaker_open_s: eval.max_breaker_open_s,
            failures_before,
            calls: AtomicU64::new(0),
            failed: AtomicU64::new(0),
            tripped: OnceLock::new(),
        }
    }

    /// Why the run was stopped, once it was.
    pub fn tripped(&self) -> Option<&str> {
        self.tripped.get().map(String::as_str)
    }

    /// Calls of this run that came back, and how many of them failed for good.
    pub fn counts(&self) -> (u64, u64) {
        (
            self.calls.load(Ordering::Relaxed),
            self.failed.load(Ordering::Relaxed),
        )
    }

    fn first_error(&self) -> String {
        self.gateway
            .failure(self.failures_before)
            .map_or_else(|| "none recorded".to_owned(), |f| f.error)
    }

    fn trip(&self, why: String) {
        let reason = format!(
            "VLM endpoint {}: {why}; first error: {}",
            self.endpoint,
            self.first_error()
        );
        if self.tripped.set(reason.clone()).is_ok() {
            tracing::error!(reason = %reason, "the run stops: its VLM calls are failing");
            self.control.stop(StopLevel::Abort);
        }
    }

    fn check_ratio(&self) {
        let (calls, failed) = self.counts();
        if calls >= self.min_calls && self.max_ratio < 1.0 {
            let ratio = failed as f64 / calls as f64;
            if ratio > self.max_ratio {
                self.trip(format!(
                    "{failed} of {calls} calls failed ({:.0} % > {:.0} % allowed by \
                     eval.max_failed_call_ratio)",
                    100.0 * ratio,
                    100.0 * self.max_ratio
                ));
            }
        }
    }

    /// Checks the breaker (the scheduler calls this periodically); returns whether the run has
    /// been stopped.
    pub fn check_breaker(&self) -> bool {
        if self.tripped().is_some() {
            return true;
        }
        if let Some(open) = self.gateway.breaker_open_for()
            && open.as_secs_f64() > self.max_breaker_open_s
        {
            self.trip(format!(
                "the circuit breaker has been open for {:.0} s (> {} s allowed by \
                 eval.max_breaker_open_s)",
                open.as_secs_f64(),
                self.max_breaker_open_s
            ));
        }
        self.tripped().is_some()
    }
}

impl Progress for HealthGuard {
    fn event(&self, event: ProgressEvent<'_>) {
        if let ProgressEvent::CallFinished { failed, .. } = &event {
            self.calls.fetch_add(1, Ordering::Relaxed);
            if *failed {
                self.failed.fetch_add(1, Ordering::Relaxed);
            }
            self.check_ratio();
        }
        self.inner.event(event);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::driver::NoProgress;
    use scope_vlm::backend::{BackendError, BoxFuture, VlmBackend};
    use scope_vlm::request::{CallKind, VlmRequest, VlmResponse};

    /// A backend that always fails: HTTP 400 "finished" (a final error), or a 500.
    #[derive(Debug)]
    struct Broken {
        status: u16,
    }

    impl VlmBackend for Broken {
        fn model(&self) -> &str {
            "broken"
        }
        fn call<'a>(
            &'a self,
            _req: &'a VlmRequest,
        ) -> BoxFuture<'a, Result<VlmResponse, BackendError>> {
            let (status, snippet, url) = (
                self.status,
                "finished".to_owned(),
                "http://127.0.0.1:9/v1".to_owned(),
            );
            Box::pin(async move {
                Err(if status >= 500 {
                    BackendError::Server {
                        status,
                        snippet,
                        url,
                    }
                } else {
                    BackendError::BadRequest {
                        status,
                        snippet,
                        url,
                    }
                })
            })
        }
    }

    fn req(text: &str) -> VlmRequest {
        VlmRequest::text(CallKind::Potential, text)
    }

    /// A guard over a gateway whose backend always fails with `status`.
    fn guarded(
        status: u16,
        vlm: &VlmConfig,
        eval: &EvalConfig,
    ) -> (Arc<Gateway>, RunControl, HealthGuard) {
        let gateway = Arc::new(Gateway::new(Arc::new(Broken { status }), vlm).unwrap());
        let control = RunControl::new();
        let guard = HealthGuard::new(
            Arc::new(NoProgress),
            gateway.clone(),
            control.clone(),
            vlm,
            eval,
        );
        (gateway, control, guard)
    }

    fn finished(failed: bool) -> ProgressEvent<'static> {
        ProgressEvent::CallFinished {
            kind: CallKind::Potential,
            tokens: 0,
            cost_usd: 0.0,
            latency_s: 0.0,
            failed,
        }
    }

    #[tokio::test]
    async fn a_failing_endpoint_stops_the_run_naming_it_and_the_first_error() {
        let mut vlm = VlmConfig {
            backend: VlmBackendKind::Openai,
            ..VlmConfig::default()
        };
        vlm.openai.base_url = "http://127.0.0.1:9/v1".into();
        let eval = EvalConfig {
            min_calls_for_failure_ratio: 4,
            max_failed_call_ratio: 0.5,
            ..EvalConfig::default()
        };
        let (gateway, control, guard) = guarded(400, &vlm, &eval);
        // The gateway's real failure: the guard quotes it.
        assert!(gateway.call(&req("hello")).await.is_err());
        for failed in [true, false, true] {
            guard.event(finished(failed));
        }
        assert_eq!(guard.tripped(), None, "3 calls are under the minimum");
        assert_eq!(control.level(), StopLevel::Run);
        guard.event(finished(false));
        assert_eq!(guard.tripped(), None, "2 of 4 is not more than half");
        guard.event(finished(true));
        let why = guard.tripped().unwrap();
        assert!(why.contains("http://127.0.0.1:9/v1"), "{why}");
        assert!(why.contains("3 of 5 calls failed"), "{why}");
        assert!(why.contains("400") && why.contains("finished"), "{why}");
        assert_eq!(control.level(), StopLevel::Abort);
        assert_eq!(guard.counts(), (5, 3));
    }

    #[tokio::test(start_paused = true)]
    async fn a_breaker_open_too_long_stops_the_run() {
        let mut vlm = VlmConfig::default();
        vlm.gateway.breaker_failures = 2;
        vlm.gateway.max_attempts = 1;
        let eval = EvalConfig {
            max_breaker_open_s: 30.0,
            ..EvalConfig::default()
        };
        let (gateway, control, guard) = guarded(500, &vlm, &eval);
        for i in 0..2 {
            let _ = gateway.call(&req(&format!("q{i}"))).await;
        }
        assert!(!guard.check_breaker(), "just opened");
        tokio::time::advance(std::time::Duration::from_secs(31)).await;
        assert!(guard.check_breaker());
        let why = guard.tripped().unwrap();
        assert!(
            why.contains("surrogate") && why.contains("circuit breaker"),
            "{why}"
        );
        assert_eq!(control.level(), StopLevel::Abort);
    }
}
