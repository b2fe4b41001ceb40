//! The phases of a step's CPU work, each timed by a span so a profiler can add them up.
//!
//! [`phase`] runs a closure inside a `debug`-level span of target [`TARGET`] whose `name` field
//! says which phase it is ([`PHASES`] lists them). Nothing records these spans by default (the
//! runtime's logs and traces run at `info`), so they cost a disabled-span check; the per-step
//! profile (`cargo bench --bench step`) enables them and sums their CPU time and allocations.
//!
//! The actors run phases at the same time (the renderer draws the next view while perception
//! integrates the last, both on rayon), so the time a span is open is not its own CPU time. For
//! the profile, [`run_phases_one_at_a_time`] makes every outermost phase wait for the one in
//! progress; the process's CPU time while a phase runs is then that phase's.

use std::cell::Cell;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

/// The `tracing` target of the phase spans.
pub const TARGET: &str = "scope::phase";

/// Every phase name, in the order a step runs them.
pub const PHASES: [&str; 13] = [
    "render",
    "integrate",
    "detect",
    "downscale",
    "objects",
    "occupancy",
    "frontiers",
    "planning",
    "snapshots",
    "frontier_images",
    "live_map",
    "encode",
    "step_map",
];

static ONE_AT_A_TIME: AtomicBool = AtomicBool::new(false);
static RUNNING: Mutex<()> = Mutex::new(());

thread_local! {
    /// Phases open on this thread (a phase inside another does not wait for itself).
    static DEPTH: Cell<u32> = const { Cell::new(0) };
}

/// For profiling only: from now on phases run one at a time across the process (see the
/// module docs). This slows a run down; nothing but the per-step profile should call it.
pub fn run_phases_one_at_a_time() {
    ONE_AT_A_TIME.store(true, Ordering::SeqCst);
}

/// Runs `f` as phase `name` (one of [`PHASES`]) and returns what it returns.
#[inline]
pub fn phase<T>(name: &'static str, f: impl FnOnce() -> T) -> T {
    let outermost = DEPTH.with(|d| d.get()) == 0;
    let _turn = (outermost && ONE_AT_A_TIME.load(Ordering::Relaxed))
        .then(|| RUNNING.lock().unwrap_or_else(|e| e.into_inner()));
    DEPTH.with(|d| d.set(d.get() + 1));
    let out = {
        let span = tracing::debug_span!(target: TARGET, "phase", name);
        let _entered = span.enter();
        f()
    };
    DEPTH.with(|d| d.set(d.get() - 1));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_nest_and_return_their_value_one_at_a_time_too() {
        assert_eq!(phase("render", || phase("encode", || 7)), 7);
        run_phases_one_at_a_time();
        // A phase inside a phase does not wait for itself.
        assert_eq!(phase("integrate", || phase("detect", || 3) + 1), 4);
        // Two threads: both finish.
        let t = std::thread::spawn(|| phase("planning", || 5));
        assert_eq!(phase("snapshots", || 6) + t.join().unwrap_or(0), 11);
    }
}
