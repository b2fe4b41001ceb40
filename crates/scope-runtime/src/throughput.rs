//! What the throughput benchmark measures and computes: calls in flight over time, process CPU
//! time and peak memory (Linux `/proc`), the lower bound on a workload's wall time, and the
//! projection of a full GOAT-Bench-sized workload from the measured model.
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

/// Inputs of the full-workload projection.
#[derive(Clone, Debug, Serialize)]
pub struct ProjectionInput {
    /// Episodes of the workload (GOAT-Bench: 360).
    pub episodes: f64,
    /// VLM calls per episode (the reference logs ~113).
    pub calls_per_episode: f64,
    /// Mean real latency of one call, weighted by the measured mix of call kinds (seconds).
    pub mean_call_s: f64,
    /// The measured critical path per call (critical path ÷ calls, uncontended, at real
    /// latency; seconds).
    pub critical_per_call_s: f64,
    /// CPU seconds per call at the paper's 1280² views (measured CPU per step ÷ calls per step).
    pub cpu_per_call_s: f64,
    /// Requests-per-minute limit of the provider.
    pub rpm: f64,
    /// Calls in flight at once (gateway limit).
    pub concurrency: f64,
    /// Cores.
    pub cores: f64,
}

/// The projection's parts and result (hours).
#[derive(Clone, Debug, Serialize)]
pub struct Projection {
    /// Total calls ÷ RPM.
    pub rpm_h: f64,
    /// Total VLM busy time ÷ concurrency.
    pub busy_over_limit_h: f64,
    /// One episode's critical path (episodes run in parallel, so one is the floor).
    pub critical_path_h: f64,
    /// Total CPU ÷ cores.
    pub cpu_h: f64,
    /// The projected wall time: the largest part.
    pub wall_h: f64,
}

/// Projects a workload's wall time from the measured model (see [`ProjectionInput`]).
pub fn project(p: &ProjectionInput) -> Projection {
    let calls = p.episodes * p.calls_per_episode;
    let rpm_h = calls / p.rpm.max(1e-9) / 60.0;
    let busy_over_limit_h = calls * p.mean_call_s / p.concurrency.max(1.0) / 3600.0;
    let critical_path_h = p.calls_per_episode * p.critical_per_call_s / 3600.0;
    let cpu_h = calls * p.cpu_per_call_s / p.cores.max(1.0) / 3600.0;
    let wall_h = rpm_h.max(busy_over_limit_h).max(critical_path_h).max(cpu_h);
    Projection {
        rpm_h,
        busy_over_limit_h,
        critical_path_h,
        cpu_h,
        wall_h,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_takes_the_binding_limit() {
        let p = project(&ProjectionInput {
            episodes: 360.0,
            calls_per_episode: 113.0,
            mean_call_s: 6.0,
            critical_per_call_s: 5.0,
            cpu_per_call_s: 0.5,
            rpm: 10_000.0,
            concurrency: 64.0,
            cores: 2.0,
        });
        // 40 680 calls: 4.07 min at 10k RPM; 40 680 × 6 s / 64 = 1.06 h; 113 × 5 s = 0.157 h;
        // 40 680 × 0.5 / 2 = 2.83 h → CPU binds.
        assert!((p.rpm_h - 40_680.0 / 10_000.0 / 60.0).abs() < 1e-9);
        assert!((p.busy_over_limit_h - 40_680.0 * 6.0 / 64.0 / 3600.0).abs() < 1e-9);
        assert!((p.cpu_h - 40_680.0 * 0.25 / 3600.0).abs() < 1e-9);
        assert_eq!(p.wall_h, p.cpu_h);
    }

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
