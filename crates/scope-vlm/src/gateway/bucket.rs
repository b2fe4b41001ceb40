//! The token bucket behind the requests-per-minute and tokens-per-minute limits. Its rate can
//! change while calls wait (a cluster worker's share of an endpoint's limits is set by the
//! coordinator; 0 lets nothing through until it is raised), so waiters look again at least
//! every 250 ms.

use std::sync::{Mutex, MutexGuard};
use std::time::Duration;
use tokio::time::Instant;

#[derive(Debug)]
struct State {
    tokens: f64,
    at: Instant,
    capacity: f64,
    per_sec: f64,
}

#[derive(Debug)]
pub(super) struct TokenBucket {
    state: Mutex<State>,
}

/// A tenth of the per-minute limit, at least 1 (0 for a zero limit): bursts stay small, so no
/// 60 s window ever sees more than 1.1 × the limit.
fn capacity_of(limit: u32) -> f64 {
    if limit == 0 {
        0.0
    } else {
        (limit as f64 / 10.0).max(1.0)
    }
}

impl TokenBucket {
    /// A bucket refilling at `limit` per minute that holds 6 s worth; `None` for 0 (no limit).
    pub(super) fn per_minute(limit: u32) -> Option<Self> {
        let capacity = capacity_of(limit);
        (limit > 0).then(|| Self {
            state: Mutex::new(State {
                tokens: capacity,
                at: Instant::now(),
                capacity,
                per_sec: limit as f64 / 60.0,
            }),
        })
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Sets the rate to `limit` per minute (0: nothing passes until it is raised); the tokens
    /// held are capped at the new capacity.
    pub(super) fn set_per_minute(&self, limit: u32) {
        let mut s = self.lock();
        let now = Instant::now();
        let elapsed = now.saturating_duration_since(s.at).as_secs_f64();
        s.tokens = (s.tokens + elapsed * s.per_sec).min(s.capacity);
        s.at = now;
        s.capacity = capacity_of(limit);
        s.per_sec = limit as f64 / 60.0;
        s.tokens = s.tokens.min(s.capacity);
    }

    /// Takes `n` tokens, waiting for them; `false` when they would come after the deadline.
    pub(super) async fn acquire(&self, n: f64, deadline: Instant) -> bool {
        loop {
            let wake = {
                let mut s = self.lock();
                let now = Instant::now();
                let elapsed = now.saturating_duration_since(s.at).as_secs_f64();
                s.tokens = (s.tokens + elapsed * s.per_sec).min(s.capacity);
                s.at = now;
                let n = n.min(s.capacity);
                if s.capacity > 0.0 && s.tokens >= n {
                    s.tokens -= n;
                    return true;
                }
                let recheck = now + Duration::from_millis(250);
                if s.per_sec > 0.0 {
                    let due = now + Duration::from_secs_f64((n - s.tokens) / s.per_sec);
                    if due > deadline {
                        return false;
                    }
                    due.min(recheck)
                } else {
                    recheck
                }
            };
            if wake >= deadline {
                return false;
            }
            tokio::time::sleep_until(wake).await;
        }
    }

    /// Corrects the bucket by the difference between the estimate and the real use.
    pub(super) fn adjust(&self, extra: f64) {
        let mut s = self.lock();
        s.tokens = (s.tokens - extra).min(s.capacity);
    }
}
