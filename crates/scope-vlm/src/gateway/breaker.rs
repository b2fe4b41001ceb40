//! The circuit breaker: closed, open after enough health failures in a row, half-open with one
//! probe at a time once the open period has passed.

use std::time::Duration;
use tokio::time::Instant;

#[derive(Debug)]
pub(super) enum BreakerState {
    Closed { failures: u32 },
    Open { until: Instant },
    HalfOpen { probe_since: Option<Instant> },
}

#[derive(Debug)]
pub(super) struct Breaker {
    pub(super) threshold: u32,
    pub(super) open_for: Duration,
    pub(super) probe_timeout: Duration,
    pub(super) state: BreakerState,
    /// When the breaker last opened from closed; cleared by the next success. It spans the
    /// open and half-open periods in between (failed probes re-open it).
    pub(super) unhealthy_since: Option<Instant>,
}

impl Breaker {
    /// `Ok(())` to go ahead, `Err(t)` to wait until `t`.
    pub(super) fn check(&mut self, now: Instant) -> Result<(), Instant> {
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

    pub(super) fn success(&mut self) {
        if !matches!(self.state, BreakerState::Closed { .. }) {
            metrics::gauge!("scope_vlm_breaker_open").set(0.0);
        }
        self.state = BreakerState::Closed { failures: 0 };
        self.unhealthy_since = None;
    }

    /// A health failure; returns whether the breaker opened now.
    pub(super) fn failure(&mut self, now: Instant) -> bool {
        if self.threshold == 0 {
            return false;
        }
        match self.state {
            BreakerState::Closed { failures } if failures + 1 >= self.threshold => {
                self.state = BreakerState::Open {
                    until: now + self.open_for,
                };
                self.unhealthy_since.get_or_insert(now);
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
    pub(super) fn neutral(&mut self) {
        if let BreakerState::HalfOpen { .. } = self.state {
            self.state = BreakerState::HalfOpen { probe_since: None };
        }
    }
}
