//! The projection of a full GOAT-Bench-sized workload from the measured model: its lower bounds
//! and a discrete-event simulation of the workload under the same limits.
//!
//! The bounds are: total calls ÷ the provider's requests per minute; total tokens ÷ its tokens
//! per minute; total VLM busy time ÷ the calls allowed in flight; one episode's critical path;
//! total CPU ÷ cores. No schedule can beat the largest of them. The simulation then plays the
//! workload out: each episode is a few chains of calls (as many as its calls overlap, from the
//! measured critical path), each call preceded by its share of CPU work on one of the cores, sent
//! when an in-flight slot is free and both token buckets (requests and tokens, refilled per
//! second) hold enough, at most `parallel` episodes at once. Its wall time against the largest
//! bound says how much the limits cost together, beyond the tightest of them alone.

use serde::Serialize;
use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};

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
    /// Tokens per call (prompt + completion), by the measured mix.
    pub tokens_per_call: f64,
    /// Requests-per-minute limit of the provider.
    pub rpm: f64,
    /// Tokens-per-minute limit of the provider.
    pub tpm: f64,
    /// Calls in flight at once (gateway limit).
    pub concurrency: f64,
    /// Episodes running at once.
    pub parallel: f64,
    /// Cores.
    pub cores: f64,
}

/// The projection's bounds and simulated wall time (hours).
#[derive(Clone, Debug, Serialize)]
pub struct Projection {
    /// Total calls ÷ RPM.
    pub rpm_h: f64,
    /// Total tokens ÷ TPM.
    pub tpm_h: f64,
    /// Total VLM busy time ÷ concurrency.
    pub busy_over_limit_h: f64,
    /// One episode's critical path (episodes run in parallel, so one is the floor).
    pub critical_path_h: f64,
    /// Total CPU ÷ cores.
    pub cpu_h: f64,
    /// The simulated wall time of the workload under all the limits at once.
    pub wall_h: f64,
    /// Total tokens of the workload.
    pub tokens: f64,
}

impl Projection {
    /// The largest bound (hours).
    pub fn bound_h(&self) -> f64 {
        self.parts().iter().map(|p| p.1).fold(0.0, f64::max)
    }

    /// The bound that binds (the largest), by name.
    pub fn binding(&self) -> &'static str {
        let b = self.bound_h();
        self.parts()
            .iter()
            .find(|p| p.1 == b)
            .map_or("none", |p| p.0)
    }

    /// The bounds by name: `requests/min`, `tokens/min`, `vlm busy/limit`, `critical path`,
    /// `cpu/cores`.
    pub fn parts(&self) -> [(&'static str, f64); 5] {
        [
            ("requests/min", self.rpm_h),
            ("tokens/min", self.tpm_h),
            ("vlm busy/limit", self.busy_over_limit_h),
            ("critical path", self.critical_path_h),
            ("cpu/cores", self.cpu_h),
        ]
    }
}

/// Projects a workload's wall time from the measured model (see the module docs).
pub fn project(p: &ProjectionInput) -> Projection {
    let calls = p.episodes * p.calls_per_episode;
    let tokens = calls * p.tokens_per_call;
    Projection {
        rpm_h: calls / p.rpm.max(1e-9) / 60.0,
        tpm_h: tokens / p.tpm.max(1e-9) / 60.0,
        busy_over_limit_h: calls * p.mean_call_s / p.concurrency.max(1.0) / 3600.0,
        critical_path_h: p.calls_per_episode * p.critical_per_call_s / 3600.0,
        cpu_h: calls * p.cpu_per_call_s / p.cores.max(1.0) / 3600.0,
        wall_h: simulate(p) / 3600.0,
        tokens,
    }
}

/// What happens next in the simulation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Event {
    /// A chain's CPU work before its next call is done.
    CpuDone(usize),
    /// A chain's call has returned.
    CallDone(usize),
    /// The token buckets may hold enough for the next call now.
    Refilled,
}

/// A token bucket refilled continuously at `rate` per second up to `cap`.
#[derive(Debug)]
struct Bucket {
    level: f64,
    rate: f64,
    cap: f64,
    at_s: f64,
}

impl Bucket {
    fn new(per_min: f64, need: f64) -> Self {
        let rate = per_min.max(1e-9) / 60.0;
        // One second's worth, and never less than one call's need.
        let cap = rate.max(need);
        Self {
            level: cap,
            rate,
            cap,
            at_s: 0.0,
        }
    }

    fn refill(&mut self, now_s: f64) {
        self.level = (self.level + (now_s - self.at_s) * self.rate).min(self.cap);
        self.at_s = now_s;
    }

    /// Seconds from `now_s` until the bucket holds `need`.
    fn wait_s(&self, need: f64) -> f64 {
        ((need - self.level) / self.rate).max(0.0)
    }
}

/// The simulated wall time (seconds) of the workload of `p` (see the module docs).
fn simulate(p: &ProjectionInput) -> f64 {
    let episodes = p.episodes.round().max(0.0) as usize;
    let calls = p.calls_per_episode.round().max(0.0) as usize;
    if episodes == 0 || calls == 0 {
        return 0.0;
    }
    // Chains per episode: how many calls overlap on average, rounded down (never optimistic).
    let overlap = if p.critical_per_call_s > 0.0 {
        (p.mean_call_s / p.critical_per_call_s).floor()
    } else {
        1.0
    };
    let chains_per_episode = (overlap.max(1.0) as usize).min(calls);
    let parallel = (p.parallel.round().max(1.0) as usize).min(episodes);
    let (mut free_cores, mut free_slots) = (
        p.cores.round().max(1.0) as usize,
        p.concurrency.round().max(1.0) as usize,
    );
    let to_us = |s: f64| (s.max(0.0) * 1e6).round() as u64;
    let (cpu_us, call_us) = (to_us(p.cpu_per_call_s), to_us(p.mean_call_s));
    let mut requests = Bucket::new(p.rpm, 1.0);
    let mut tokens = Bucket::new(p.tpm, p.tokens_per_call);

    // Per chain: its episode and calls left; per episode: chains left.
    let mut chain_episode: Vec<usize> = Vec::new();
    let mut chain_left: Vec<usize> = Vec::new();
    let mut episode_chains: Vec<usize> = Vec::new();
    let mut cpu_queue: VecDeque<usize> = VecDeque::new();
    let mut call_queue: VecDeque<usize> = VecDeque::new();
    let mut events: BinaryHeap<Reverse<(u64, Event)>> = BinaryHeap::new();
    let mut refill_pending = false;
    let mut now_us = 0u64;

    let admit = |chain_episode: &mut Vec<usize>,
                 chain_left: &mut Vec<usize>,
                 episode_chains: &mut Vec<usize>,
                 cpu_queue: &mut VecDeque<usize>| {
        let e = episode_chains.len();
        episode_chains.push(chains_per_episode);
        for c in 0..chains_per_episode {
            // Calls split as evenly as they go.
            let n = calls / chains_per_episode + usize::from(c < calls % chains_per_episode);
            chain_episode.push(e);
            chain_left.push(n);
            cpu_queue.push_back(chain_left.len() - 1);
        }
    };
    for _ in 0..parallel {
        admit(
            &mut chain_episode,
            &mut chain_left,
            &mut episode_chains,
            &mut cpu_queue,
        );
    }
    loop {
        while free_cores > 0 {
            let Some(c) = cpu_queue.pop_front() else {
                break;
            };
            free_cores -= 1;
            events.push(Reverse((now_us + cpu_us, Event::CpuDone(c))));
        }
        let now_s = now_us as f64 / 1e6;
        while free_slots > 0 && !call_queue.is_empty() {
            requests.refill(now_s);
            tokens.refill(now_s);
            let wait = requests.wait_s(1.0).max(tokens.wait_s(p.tokens_per_call));
            if wait > 0.0 {
                if !refill_pending {
                    refill_pending = true;
                    // At least a microsecond later, so time always moves on.
                    events.push(Reverse((now_us + to_us(wait).max(1), Event::Refilled)));
                }
                break;
            }
            requests.level -= 1.0;
            tokens.level -= p.tokens_per_call;
            if let Some(c) = call_queue.pop_front() {
                free_slots -= 1;
                events.push(Reverse((now_us + call_us, Event::CallDone(c))));
            }
        }
        let Some(Reverse((t, event))) = events.pop() else {
            break;
        };
        now_us = t;
        match event {
            Event::CpuDone(c) => {
                free_cores += 1;
                call_queue.push_back(c);
            }
            Event::CallDone(c) => {
                free_slots += 1;
                chain_left[c] -= 1;
                if chain_left[c] > 0 {
                    cpu_queue.push_back(c);
                } else {
                    let e = chain_episode[c];
                    episode_chains[e] -= 1;
                    if episode_chains[e] == 0 && episode_chains.len() < episodes {
                        admit(
                            &mut chain_episode,
                            &mut chain_left,
                            &mut episode_chains,
                            &mut cpu_queue,
                        );
                    }
                }
            }
            Event::Refilled => refill_pending = false,
        }
    }
    now_us as f64 / 1e6
}

#[cfg(test)]
mod tests {
    use super::*;

    fn goat(cpu_per_call_s: f64, rpm: f64, tpm: f64) -> ProjectionInput {
        ProjectionInput {
            episodes: 360.0,
            calls_per_episode: 113.0,
            mean_call_s: 6.0,
            critical_per_call_s: 3.0,
            cpu_per_call_s,
            tokens_per_call: 2_300.0,
            rpm,
            tpm,
            concurrency: 64.0,
            parallel: 64.0,
            cores: 2.0,
        }
    }

    #[test]
    fn the_bounds_are_the_workload_over_each_limit() {
        let p = project(&goat(0.5, 10_000.0, 2_000_000.0));
        let calls = 360.0 * 113.0;
        assert!((p.rpm_h - calls / 10_000.0 / 60.0).abs() < 1e-9);
        assert!((p.tpm_h - calls * 2_300.0 / 2e6 / 60.0).abs() < 1e-9);
        assert!((p.busy_over_limit_h - calls * 6.0 / 64.0 / 3600.0).abs() < 1e-9);
        assert!((p.critical_path_h - 113.0 * 3.0 / 3600.0).abs() < 1e-9);
        assert!((p.cpu_h - calls * 0.25 / 3600.0).abs() < 1e-9);
        // 40 680 × 0.5 s / 2 cores = 2.83 h: CPU binds.
        assert_eq!(p.binding(), "cpu/cores");
        assert_eq!(p.bound_h(), p.cpu_h);
    }

    #[test]
    fn the_simulation_never_beats_the_largest_bound_and_comes_close_when_one_limit_binds() {
        for (cpu, rpm, tpm, binding) in [
            (0.5, 10_000.0, 2e6, "cpu/cores"),
            (0.01, 10_000.0, 1e6, "tokens/min"),
            (0.01, 300.0, 1e9, "requests/min"),
            (0.01, 1e6, 1e9, "vlm busy/limit"),
        ] {
            let p = project(&goat(cpu, rpm, tpm));
            assert_eq!(p.binding(), binding, "{p:?}");
            assert!(p.wall_h >= p.bound_h() * 0.999, "{p:?}");
            assert!(p.wall_h <= p.bound_h() * 1.2, "{binding}: {p:?}");
        }
    }

    #[test]
    fn one_episode_at_a_time_is_its_critical_path_times_the_episodes() {
        let mut input = goat(0.0, 1e9, 1e12);
        input.parallel = 1.0;
        input.episodes = 3.0;
        input.critical_per_call_s = 6.0; // no overlap: one chain
        let p = project(&input);
        let expect_h = 3.0 * 113.0 * 6.0 / 3600.0;
        assert!((p.wall_h - expect_h).abs() < 1e-3, "{p:?}");
    }

    #[test]
    fn an_empty_workload_takes_no_time() {
        let mut input = goat(0.5, 10_000.0, 2e6);
        input.episodes = 0.0;
        assert_eq!(project(&input).wall_h, 0.0);
    }
}
