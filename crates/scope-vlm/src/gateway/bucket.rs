//! The token bucket behind the requests-per-minute and tokens-per-minute limits.

use std::sync::{Mutex, MutexGuard};
use std::time::Duration;
use tokio::time::Instant;

#[derive(Debug)]
pub(super) struct TokenBucket {
    capacity: f64,
    per_sec: f64,
    state: Mutex<(f64, Instant)>,
}

impl TokenBucket {
    /// A bucket refilling at `limit` per minute that holds 6 s worth (a tenth of the limit, at
    /// least 1): bursts stay small, so no 60 s window ever sees more than 1.1 × the limit.
    pub(super) fn per_minute(limit: u32) -> Option<Self> {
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
    pub(super) async fn acquire(&self, n: f64, deadline: Instant) -> bool {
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
    pub(super) fn adjust(&self, extra: f64) {
        let mut s = self.lock();
        s.0 = (s.0 - extra).min(self.capacity);
    }
}
