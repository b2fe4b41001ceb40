//! Latency (log-normal per call kind, `time_scale` applied) and fault injection (429, 500,
//! hangs, truncated bodies, drawn per attempt), plus the async `VlmBackend` wiring.

use super::{Fault, Surrogate};
#[cfg(feature = "io")]
use crate::backend::{BackendError, BoxFuture, VlmBackend};
#[cfg(feature = "io")]
use crate::request::VlmResponse;
use crate::request::{CallKind, VlmRequest};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::time::Duration;

impl Surrogate {
    /// The latency this request takes (deterministic; `time_scale` applied).
    pub fn latency(&self, req: &VlmRequest) -> Duration {
        let mean = match req.kind {
            CallKind::DecisionGoat | CallKind::DecisionEqa => self.cfg.latency_decision_s,
            CallKind::Potential => self.cfg.latency_potential_s,
            CallKind::Prefilter => self.cfg.latency_prefilter_s,
            CallKind::Validate => self.cfg.latency_validate_s,
            CallKind::AnswerJudge => self.cfg.latency_judge_s,
            CallKind::BlindAnswer => self.cfg.latency_blind_s,
        } as f64
            * self.cfg.time_scale as f64;
        if mean <= 0.0 {
            return Duration::ZERO;
        }
        let sigma = self.cfg.latency_sigma as f64;
        let mut rng = self.rng(&req.surrogate_key(), "latency", 0);
        let z = normal(&mut rng);
        let secs = (mean.ln() - sigma * sigma / 2.0 + sigma * z).exp();
        Duration::from_secs_f64(secs.clamp(0.0, 3600.0))
    }

    /// The fault injected into the next attempt at this request, if any (advances the
    /// request's attempt counter).
    pub fn next_fault(&self, req: &VlmRequest) -> Option<Fault> {
        let f = &self.cfg.faults;
        if f.rate_429 + f.rate_500 + f.rate_timeout + f.rate_truncated <= 0.0 {
            return None;
        }
        let key = req.surrogate_key();
        let n = {
            let mut map = self.attempts.lock().unwrap_or_else(|e| e.into_inner());
            let c = map.entry(key).or_insert(0);
            *c += 1;
            *c
        };
        let u: f32 = self.rng(&key, "fault", n).random();
        let mut acc = f.rate_429;
        if u < acc {
            return Some(Fault::RateLimited(Duration::from_secs_f32(f.retry_after_s)));
        }
        acc += f.rate_500;
        if u < acc {
            return Some(Fault::Server);
        }
        acc += f.rate_timeout;
        if u < acc {
            return Some(Fault::Hang(Duration::from_secs_f32(f.hang_s)));
        }
        acc += f.rate_truncated;
        if u < acc {
            return Some(Fault::Truncated);
        }
        None
    }

    /// One attempt: draws a fault, sleeps the latency, answers. A hang sleeps `hang_s` and then
    /// reports the fault (the client should have given up long before).
    ///
    /// # Errors
    /// The injected [`Fault`].
    #[cfg(feature = "io")]
    pub async fn respond(&self, req: &VlmRequest) -> Result<VlmResponse, Fault> {
        let fault = self.next_fault(req);
        if let Some(Fault::Hang(d)) = fault {
            tokio::time::sleep(d).await;
            return Err(Fault::Hang(d));
        }
        let lat = self.latency(req);
        if !lat.is_zero() {
            tokio::time::sleep(lat).await;
        }
        if let Some(f) = fault {
            return Err(f);
        }
        Ok(self.answer(req))
    }
}

#[cfg(feature = "io")]
impl VlmBackend for Surrogate {
    fn model(&self) -> &str {
        &self.cfg.model
    }

    fn call<'a>(&'a self, req: &'a VlmRequest) -> BoxFuture<'a, Result<VlmResponse, BackendError>> {
        Box::pin(async move {
            let url = "surrogate://in-process".to_owned();
            self.respond(req).await.map_err(|f| match f {
                Fault::RateLimited(d) => BackendError::RateLimited {
                    retry_after: Some(d),
                    url,
                },
                Fault::Server => BackendError::Server {
                    status: 500,
                    snippet: "injected server error".into(),
                    url,
                },
                Fault::Hang(after) => BackendError::Timeout { after, url },
                Fault::Truncated => BackendError::Malformed {
                    message: "injected truncated body".into(),
                    url,
                },
            })
        })
    }
}

/// A standard normal draw (Box–Muller).
pub(super) fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-12);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
