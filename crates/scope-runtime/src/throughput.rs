//! What the throughput benchmark measures and computes: calls in flight over time, process CPU
//! time and peak memory (Linux `/proc`) and the lower bound on a workload's wall time (the
//! projection of a full workload is [`crate::projection`]).
//!
//! The lower bound of a workload is the largest of: its total VLM busy time over the gateway's
//! concurrency limit, the longest episode's critical path of dependent calls (each episode's
//! steps run one after another; inside a step the estimate phase runs together, decisions and
//! validations in turn), and its total CPU time over the cores. No schedule can beat it.

use crate::driver::{Progress, ProgressEvent};
use crate::record::EpisodeRecord;
use serde::Serialize;
use std::sync::Mutex;
use std::time::Instant;

#[derive(Debug)]
struct MeterState {
    last: Instant,
    in_flight: u64,
    integral: f64,
    peak: u64,
    started: Instant,
}

/// A progress sink that integrates the number of VLM calls in flight over time.
#[derive(Debug)]
pub struct InFlightMeter {
    state: Mutex<MeterState>,
}

impl Default for InFlightMeter {
    fn default() -> Self {
        let now = Instant::now();
        Self {
            state: Mutex::new(MeterState {
                last: now,
                in_flight: 0,
                integral: 0.0,
                peak: 0,
                started: now,
            }),
        }
    }
}

impl InFlightMeter {
    fn bump(&self, up: bool) {
        let mut s = self.state.lock().unwrap_or_else(|e| e.into_inner());
        let now = Instant::now();
        let dt = now.duration_since(s.last).as_secs_f64();
        s.integral += dt * s.in_flight as f64;
        s.last = now;
        if up {
            s.in_flight += 1;
            s.peak = s.peak.max(s.in_flight);
        } else {
            s.in_flight = s.in_flight.saturating_sub(1);
        }
    }

    /// Time-weighted mean of calls in flight since the meter was made, and the peak.
    pub fn mean_and_peak(&self) -> (f64, u64) {
        let s = self.state.lock().unwrap_or_else(|e| e.into_inner());
        let now = Instant::now();
        let integral = s.integral + now.duration_since(s.last).as_secs_f64() * s.in_flight as f64;
        let span = now.duration_since(s.started).as_secs_f64().max(1e-9);
        (integral / span, s.peak)
    }
}

impl Progress for InFlightMeter {
    fn event(&self, event: ProgressEvent<'_>) {
        match event {
            ProgressEvent::CallStarted(_) => self.bump(true),
            ProgressEvent::CallFinished { .. } => self.bump(false),
            _ => {}
        }
    }
}

/// CPU time of this process so far (seconds, user + system), from `/proc/self/stat`; `None`
/// where `/proc` is not available.
pub fn process_cpu_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name (which may contain spaces) start after the last ')'.
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the whole line: 12 and 13 after the name.
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    // Linux reports them in USER_HZ, fixed at 100 by the kernel ABI.
    Some((utime + stime) / 100.0)
}

/// Peak resident set size of this process (bytes, `VmHWM`), `None` without `/proc`.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Current resident set size (bytes, `VmRSS`), `None` without `/proc`.
pub fn rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Resets the peak RSS to the current RSS (`/proc/self/clear_refs`); false when not possible.
pub fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", b"5").is_ok()
}

/// The lower bound on a workload's wall time and its three parts (seconds).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LowerBound {
    /// Total VLM busy time ÷ the concurrency limit.
    pub vlm_over_limit_s: f64,
    /// The longest episode's VLM critical path.
    pub critical_path_s: f64,
    /// Total CPU time ÷ cores.
    pub cpu_over_cores_s: f64,
}

impl LowerBound {
    /// The bound of `episodes` (records of an uncontended run, whose latencies are the pure
    /// call times), with `cpu_s` of CPU work, `limit` calls at once and `cores` cores.
    pub fn of(episodes: &[EpisodeRecord], cpu_s: f64, limit: u32, cores: usize) -> Self {
        let busy: f64 = episodes.iter().map(|e| e.vlm().latency_s).sum();
        let critical = episodes
            .iter()
            .map(|e| e.vlm().critical_s)
            .fold(0.0, f64::max);
        Self {
            vlm_over_limit_s: busy / f64::from(limit.max(1)),
            critical_path_s: critical,
            cpu_over_cores_s: cpu_s / cores.max(1) as f64,
        }
    }

    /// The bound: the largest part.
    pub fn bound_s(&self) -> f64 {
        self.vlm_over_limit_s
            .max(self.critical_path_s)
            .max(self.cpu_over_cores_s)
    }

    /// Which part binds (`vlm/limit`, `critical path`, `cpu/cores`).
    pub fn binding(&self) -> &'static str {
        let b = self.bound_s();
        if b == self.vlm_over_limit_s {
            "vlm/limit"
        } else if b == self.critical_path_s {
            "critical path"
        } else {
            "cpu/cores"
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn meter_integrates_calls_in_flight() {
        let m = InFlightMeter::default();
        m.event(ProgressEvent::CallStarted(scope_vlm::CallKind::Potential));
        m.event(ProgressEvent::CallStarted(scope_vlm::CallKind::Potential));
        std::thread::sleep(std::time::Duration::from_millis(20));
        let (mean, peak) = m.mean_and_peak();
        assert_eq!(peak, 2);
        assert!(mean > 0.0 && mean <= 2.0, "{mean}");
    }

    #[test]
    fn proc_readings_exist_on_linux() {
        assert!(process_cpu_s().is_some());
        assert!(peak_rss_bytes().is_some_and(|b| b > 0));
        assert!(rss_bytes().is_some_and(|b| b > 0));
    }
}
