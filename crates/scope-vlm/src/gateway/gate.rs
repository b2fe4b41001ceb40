//! The gateway's in-flight limit as a gate whose size can change while calls run: a cluster
//! worker's share of an endpoint's `max_concurrent` is resized by the coordinator. Shrinking
//! takes free permits at once and the rest as running calls return them, so the calls in
//! flight never exceed the size once those have returned; growing first cancels what is still
//! owed.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, MutexGuard};
use tokio::sync::{AcquireError, Semaphore, SemaphorePermit};

#[derive(Debug)]
pub(super) struct Gate {
    sem: Semaphore,
    /// (size, permits owed: to be forgotten when running calls return them).
    state: Mutex<(usize, usize)>,
    in_flight: AtomicUsize,
}

/// One call's slot; returns it (or pays what a shrink owes) when dropped.
#[derive(Debug)]
pub(super) struct GatePermit<'a> {
    gate: &'a Gate,
    permit: Option<SemaphorePermit<'a>>,
}

impl Gate {
    pub(super) fn new(size: usize) -> Self {
        Self {
            sem: Semaphore::new(size),
            state: Mutex::new((size, 0)),
            in_flight: AtomicUsize::new(0),
        }
    }

    fn lock(&self) -> MutexGuard<'_, (usize, usize)> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub(super) async fn acquire(&self) -> Result<GatePermit<'_>, AcquireError> {
        let permit = self.sem.acquire().await?;
        self.in_flight.fetch_add(1, Ordering::SeqCst);
        Ok(GatePermit {
            gate: self,
            permit: Some(permit),
        })
    }

    /// Sets the size (0 blocks every new call until it grows).
    pub(super) fn resize(&self, size: usize) {
        let mut s = self.lock();
        let (old, owed) = *s;
        if size >= old {
            let grow = size - old;
            let cancel = owed.min(grow);
            self.sem.add_permits(grow - cancel);
            *s = (size, owed - cancel);
        } else {
            let shrink = old - size;
            let taken = self.sem.forget_permits(shrink);
            *s = (size, owed + shrink - taken);
        }
    }

    /// The size.
    pub(super) fn size(&self) -> usize {
        self.lock().0
    }

    /// Calls holding a slot now.
    pub(super) fn in_flight(&self) -> usize {
        self.in_flight.load(Ordering::SeqCst)
    }
}

impl Drop for GatePermit<'_> {
    fn drop(&mut self) {
        let mut s = self.gate.lock();
        self.gate.in_flight.fetch_sub(1, Ordering::SeqCst);
        if let Some(p) = self.permit.take() {
            if s.1 > 0 {
                s.1 -= 1;
                p.forget();
            } else {
                drop(p);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Gate;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// Any interleaving of takes, returns and resizes: once the calls running at a resize
        /// have returned, the slots taken never exceed the size, and every slot a size allows
        /// can be taken.
        #[test]
        fn held_slots_follow_the_size(ops in prop::collection::vec((0u8..3, 0usize..6), 1..80)) {
            let rt = tokio::runtime::Builder::new_current_thread().enable_time().build().unwrap();
            rt.block_on(async {
                let gate = Gate::new(3);
                let mut held = Vec::new();
                // Slots held at the last shrink that have not returned yet.
                let mut over = 0usize;
                for (op, n) in ops {
                    match op {
                        0 => {
                            if let Ok(Ok(p)) = tokio::time::timeout(
                                std::time::Duration::from_millis(1), gate.acquire()).await {
                                held.push(p);
                            }
                        }
                        1 => {
                            if !held.is_empty() {
                                held.remove(n % held.len());
                                over = over.saturating_sub(1);
                            }
                        }
                        _ => {
                            gate.resize(n);
                            over = held.len().saturating_sub(n);
                        }
                    }
                    prop_assert_eq!(gate.in_flight(), held.len());
                    prop_assert!(held.len() <= gate.size() + over,
                        "{} held, size {}, {} over", held.len(), gate.size(), over);
                }
                // Returning everything leaves exactly `size` slots to take.
                held.clear();
                let size = gate.size();
                let mut again = Vec::new();
                for _ in 0..size + 1 {
                    if let Ok(Ok(p)) = tokio::time::timeout(
                        std::time::Duration::from_millis(1), gate.acquire()).await {
                        again.push(p);
                    }
                }
                prop_assert_eq!(again.len(), size);
                Ok(())
            })?;
        }
    }
}
