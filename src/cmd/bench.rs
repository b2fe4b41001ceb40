//! `scope bench throughput`: the benchmark behind the runtime's reason to exist. The same N
//! generated episodes run (a) `serial` — one episode at a time, one VLM call at a time, the
//! reference harness's order — and (b) concurrently at parallelism K, with the surrogate's
//! measured latency model scaled by a time factor. It prints both wall times and their ratio,
//! VLM calls per second, the mean number of calls in flight against the gateway limit, CPU
//! utilisation, peak memory per episode (a separate phase at the paper's 1280² views), the
//! workload's lower bound on wall time with the measured time as a multiple of it, and the
//! projection of a full GOAT-Bench-sized workload at real latencies (its bounds, including the
//! provider's request and token rates, and its simulated wall time). Every figure with a target
//! is printed next to it with `met` or `NOT met`. `scope bench cluster` is in
//! [`super::bench_cluster`].

use super::{Classify as _, CmdResult, bad_input};
use scope_core::ScopeConfig;
use scope_core::config::Schedule;
use scope_runtime::driver::Progress;
use scope_runtime::projection::{ProjectionInput, project};
use scope_runtime::record::EpisodeRecord;
use scope_runtime::scheduler::{RunOutcome, RunPlan, run};
use scope_runtime::spec::{Benchmark, EpisodeSpec, generated};
use scope_runtime::summary::RunSummary;
use scope_runtime::throughput::{
    InFlightMeter, LowerBound, peak_rss_bytes, process_cpu_s, reset_peak_rss, rss_bytes,
};
use std::sync::Arc;

/// `scope bench` subcommands.
#[derive(clap::Subcommand, Debug)]
pub enum BenchCmd {
    /// Serial vs concurrent on the same episodes, lower bound, memory, projection.
    Throughput(ThroughputArgs),
    /// The cluster on loopback (nats-server, coordinator, N workers) against one process at the
    /// same total K: throughput and the queue's overhead per episode.
    Cluster(super::bench_cluster::ClusterArgs),
}

/// Arguments of `scope bench throughput`.
#[derive(clap::Args, Debug)]
pub struct ThroughputArgs {
    /// Episodes (generated houses, one episode each).
    #[arg(long, default_value_t = 32)]
    pub episodes: usize,
    /// Episodes at once in the concurrent run.
    #[arg(long, default_value_t = 32)]
    pub parallel: u32,
    /// Factor on the surrogate's measured latencies (1/20 by default).
    #[arg(long, default_value_t = 0.05)]
    pub time_factor: f32,
    /// Observation size of the throughput runs (pixels, square).
    #[arg(long, default_value_t = 160)]
    pub image_size: u32,
    /// Subtasks kept per episode.
    #[arg(long, default_value_t = 1)]
    pub subtasks: usize,
    /// Step budget per subtask.
    #[arg(long, default_value_t = 6)]
    pub steps: u32,
    /// Episodes of the memory phase at the paper's 1280² views (0 skips it).
    #[arg(long, default_value_t = 4)]
    pub memory_episodes: usize,
    /// Run seed (picks the houses).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Calls per episode of the projected full workload (the reference logs ~113).
    #[arg(long, default_value_t = 113.0)]
    pub project_calls: f64,
    /// Episodes of the projected workload (GOAT-Bench val: 360).
    #[arg(long, default_value_t = 360.0)]
    pub project_episodes: f64,
    /// Provider requests-per-minute limit of the projection.
    #[arg(long, default_value_t = 10_000.0)]
    pub project_rpm: f64,
    /// Provider tokens-per-minute limit of the projection.
    #[arg(long, default_value_t = 2_000_000.0)]
    pub project_tpm: f64,
    /// Episodes at once in the projected workload.
    #[arg(long, default_value_t = 64.0)]
    pub project_parallel: f64,
}

/// Target: CPU per step at 1280² (seconds).
const TARGET_CPU_PER_STEP_S: f64 = 0.15;
/// Target: the concurrent run's speed-up over the serial one.
const TARGET_SPEEDUP: f64 = 20.0;
/// Target: the concurrent run's wall time as a multiple of its lower bound.
const TARGET_OVER_BOUND: f64 = 1.25;
/// Target: memory per running 1280² episode (MB).
const TARGET_MB_PER_EPISODE: f64 = 150.0;
/// Target: the projected wall time as a multiple of its largest bound.
const TARGET_PROJECTION_OVER_BOUND: f64 = 1.2;

/// `met` or `NOT met`.
fn verdict(ok: bool) -> &'static str {
    if ok { "met" } else { "NOT met" }
}

/// `cfg` with `edit` applied, validated again.
fn adjusted(cfg: &ScopeConfig, edit: impl FnOnce(&mut ScopeConfig)) -> CmdResult<ScopeConfig> {
    let mut out = cfg.clone();
    edit(&mut out);
    out.validate()
        .input_ctx(|| "invalid benchmark configuration".to_owned())?;
    Ok(out)
}

struct Phase {
    outcome: RunOutcome,
    cpu_s: f64,
    meter: Arc<InFlightMeter>,
    peak_rss: Option<u64>,
    rss_before: Option<u64>,
}

fn run_phase(specs: Vec<EpisodeSpec>, cfg: ScopeConfig, seed: u64, tag: &str) -> CmdResult<Phase> {
    let meter = Arc::new(InFlightMeter::default());
    reset_peak_rss();
    let rss_before = rss_bytes();
    let cpu0 = process_cpu_s().unwrap_or(0.0);
    let plan = RunPlan {
        cfg: Arc::new(cfg.clone()),
        seed,
        prefix: format!("scopebench_{}_{tag}", std::process::id()),
    };
    let vlm = cfg.vlm.clone();
    let progress: Arc<dyn Progress> = meter.clone();
    let outcome = run(
        specs,
        &plan,
        move || scope_vlm::Gateway::from_config(&vlm).map_err(|e| e.to_string()),
        progress,
        &mut |_r: &EpisodeRecord| Ok(()),
    )
    .work_ctx(|| format!("the {tag} run stopped"))?;
    let cpu_s = process_cpu_s().unwrap_or(0.0) - cpu0;
    Ok(Phase {
        outcome,
        cpu_s,
        meter,
        peak_rss: peak_rss_bytes(),
        rss_before,
    })
}

fn calls(o: &RunOutcome) -> u64 {
    o.episodes
        .iter()
        .map(|e| u64::from(e.vlm().total_calls()))
        .sum()
}

/// Runs `scope bench throughput` or `scope bench cluster` (which passes the global `--config`
/// `file` and `--set`s to the processes it starts).
///
/// # Errors
/// Bad arguments (exit 2) or a run that cannot start (exit 1).
pub fn run_bench(
    cmd: BenchCmd,
    cfg: &ScopeConfig,
    file: Option<&std::path::Path>,
    sets: &[String],
) -> CmdResult {
    let a = match cmd {
        BenchCmd::Throughput(a) => a,
        BenchCmd::Cluster(c) => return super::bench_cluster::run_bench_cluster(c, file, sets),
    };
    if a.episodes == 0 || a.parallel == 0 || a.subtasks == 0 || a.steps == 0 {
        return Err(bad_input(anyhow::anyhow!(
            "--episodes, --parallel, --subtasks and --steps must be at least 1"
        )));
    }
    if !(a.time_factor > 0.0 && a.time_factor.is_finite()) {
        return Err(bad_input(anyhow::anyhow!(
            "--time-factor must be a positive number"
        )));
    }
    let base = adjusted(cfg, |c| {
        c.vlm.surrogate.time_scale = a.time_factor;
        c.agent.image_width = a.image_size;
        c.agent.image_height = a.image_size;
        c.runtime.step_budget_min = a.steps;
        c.runtime.step_budget_area_factor = 0.0;
    })?;
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    eprintln!(
        "generating {} houses (one GOAT episode each, {} subtask(s), {} steps per subtask)...",
        a.episodes, a.subtasks, a.steps
    );
    let t_gen = std::time::Instant::now();
    let mut specs = generated(Benchmark::Goat, a.episodes, a.seed, &base)
        .work_ctx(|| "cannot generate the episodes".to_owned())?;
    for s in &mut specs {
        s.subtasks.truncate(a.subtasks);
    }
    eprintln!("generated in {:.1} s", t_gen.elapsed().as_secs_f64());

    let mut serial_cfg = base.clone();
    serial_cfg.runtime.schedule = Schedule::Serial;
    eprintln!("(a) serial: one episode, one call at a time ...");
    let sa = run_phase(specs.clone(), serial_cfg, a.seed, "serial")?;
    let mut conc_cfg = base.clone();
    conc_cfg.runtime.schedule = Schedule::Concurrent;
    conc_cfg.runtime.parallel_episodes = a.parallel;
    eprintln!("(b) concurrent: {} episodes at once ...", a.parallel);
    let sb = run_phase(specs, conc_cfg, a.seed, "concurrent")?;

    let sum_a = RunSummary::of(&sa.outcome.episodes, sa.outcome.wall_s);
    let sum_b = RunSummary::of(&sb.outcome.episodes, sb.outcome.wall_s);
    let identical = sum_a.overall == sum_b.overall
        && sum_a.steps == sum_b.steps
        && sum_a.vlm.calls == sum_b.vlm.calls;
    let limit = base.vlm.gateway.max_concurrent;
    let lb = LowerBound::of(&sa.outcome.episodes, sa.cpu_s, limit, cores);
    let (wa, wb) = (sa.outcome.wall_s, sb.outcome.wall_s);
    let (mean_a, _) = sa.meter.mean_and_peak();
    let (mean_b, peak_b) = sb.meter.mean_and_peak();
    let ca = calls(&sa.outcome);

    println!(
        "scope bench throughput: {} episodes x {} subtask(s), <= {} steps each, {}² views, latencies x{}",
        a.episodes, a.subtasks, a.steps, a.image_size, a.time_factor
    );
    println!(
        "  results identical across schedules: {}",
        if identical { "yes" } else { "NO" }
    );
    println!(
        "  steps {}, VLM calls {} (serial) / {} (concurrent), failed episodes {} / {}",
        sum_a.steps,
        ca,
        calls(&sb.outcome),
        sum_a.failed.len(),
        sum_b.failed.len()
    );
    println!("  {:<28} {:>10} {:>10}", "", "serial", "concurrent");
    println!("  {:<28} {:>10.1} {:>10.1}", "wall time (s)", wa, wb);
    println!(
        "  {:<28} {:>10.1} {:>10.1}",
        "VLM calls per second",
        ca as f64 / wa.max(1e-9),
        calls(&sb.outcome) as f64 / wb.max(1e-9)
    );
    println!(
        "  {:<28} {:>10.2} {:>10.2}   (gateway limit {limit}, peak {peak_b})",
        "mean calls in flight", mean_a, mean_b
    );
    println!(
        "  {:<28} {:>9.0}% {:>9.0}%   ({cores} cores)",
        "CPU utilisation",
        100.0 * sa.cpu_s / (wa * cores as f64).max(1e-9),
        100.0 * sb.cpu_s / (wb * cores as f64).max(1e-9)
    );
    let speedup = wa / wb.max(1e-9);
    println!(
        "  speed-up concurrent vs serial: {speedup:.1}x (target >= {TARGET_SPEEDUP}x at K = 32, latencies / 20): {}",
        verdict(speedup >= TARGET_SPEEDUP)
    );
    println!(
        "  lower bound {:.2} s = max(VLM busy / limit {:.2} s, longest critical path {:.2} s, CPU / cores {:.2} s) -> {} binds",
        lb.bound_s(),
        lb.vlm_over_limit_s,
        lb.critical_path_s,
        lb.cpu_over_cores_s,
        lb.binding()
    );
    let over = wb / lb.bound_s().max(1e-9);
    println!(
        "  concurrent wall = {over:.2}x the lower bound (target <= {TARGET_OVER_BOUND}x): {}; serial = {:.1}x",
        verdict(over <= TARGET_OVER_BOUND),
        wa / lb.bound_s().max(1e-9)
    );
    if let (Some(p), Some(r0)) = (sb.peak_rss, sb.rss_before) {
        println!(
            "  peak RSS of the concurrent run {:.0} MB ({:.1} MB per episode above the {:.0} MB before)",
            p as f64 / 1e6,
            p.saturating_sub(r0) as f64 / 1e6 / a.parallel.min(a.episodes as u32) as f64,
            r0 as f64 / 1e6
        );
    }

    // Memory (and CPU per step) at the paper's 1280² views.
    let mut cpu_per_step_1280 = None;
    if a.memory_episodes > 0 {
        let mcfg = adjusted(&base, |c| {
            c.agent.image_width = 1280;
            c.agent.image_height = 1280;
            c.runtime.parallel_episodes = a.memory_episodes as u32;
            c.runtime.schedule = Schedule::Concurrent;
        })?;
        eprintln!("(c) memory: {} episodes at 1280² ...", a.memory_episodes);
        let mut mspecs = generated(Benchmark::Goat, a.memory_episodes, a.seed, &mcfg)
            .work_ctx(|| "cannot generate the episodes".to_owned())?;
        for s in &mut mspecs {
            s.subtasks.truncate(a.subtasks);
        }
        let sm = run_phase(mspecs, mcfg, a.seed, "memory")?;
        let steps: u32 = sm.outcome.episodes.iter().map(|e| e.steps).sum();
        let map_peak = sm
            .outcome
            .episodes
            .iter()
            .map(|e| e.map_bytes)
            .max()
            .unwrap_or(0);
        if let (Some(p), Some(r0)) = (sm.peak_rss, sm.rss_before) {
            let per = p.saturating_sub(r0) as f64 / 1e6 / a.memory_episodes as f64;
            println!(
                "  memory at 1280², {} episodes at once: peak RSS {:.0} MB, {:.1} MB per running episode above the {:.0} MB before (target <= {TARGET_MB_PER_EPISODE} MB): {}; largest map+memory heap {:.1} MB",
                a.memory_episodes,
                p as f64 / 1e6,
                per,
                r0 as f64 / 1e6,
                verdict(per <= TARGET_MB_PER_EPISODE),
                map_peak as f64 / 1e6
            );
        }
        if steps > 0 {
            let per_step = sm.cpu_s / f64::from(steps);
            cpu_per_step_1280 = Some(per_step);
            println!(
                "  CPU per step at 1280²: {per_step:.3} s ({steps} steps, {:.1} s CPU) (target <= {TARGET_CPU_PER_STEP_S} s): {}",
                sm.cpu_s,
                verdict(per_step <= TARGET_CPU_PER_STEP_S)
            );
        }
    }

    // Projection of a full GOAT-Bench-sized workload at real latencies.
    let s = &base.vlm.surrogate;
    let real = |kind: &str| -> f64 {
        f64::from(match kind {
            "decision-goat" | "decision-eqa" => s.latency_decision_s,
            "potential" => s.latency_potential_s,
            "prefilter" => s.latency_prefilter_s,
            "validate" => s.latency_validate_s,
            _ => s.latency_judge_s,
        })
    };
    let total: u32 = sum_a.vlm.calls.values().sum();
    let mean_call_s = if total == 0 {
        0.0
    } else {
        sum_a
            .vlm
            .calls
            .iter()
            .map(|(k, n)| real(k) * f64::from(*n))
            .sum::<f64>()
            / f64::from(total)
    };
    let critical: f64 = sa.outcome.episodes.iter().map(|e| e.vlm().critical_s).sum();
    let calls_per_step = f64::from(total) / f64::from(sum_a.steps.max(1));
    let tokens_per_call =
        (sum_a.vlm.prompt_tokens + sum_a.vlm.completion_tokens) as f64 / f64::from(total.max(1));
    let p = project(&ProjectionInput {
        episodes: a.project_episodes,
        calls_per_episode: a.project_calls,
        mean_call_s,
        critical_per_call_s: critical / f64::from(a.time_factor) / f64::from(total.max(1)),
        cpu_per_call_s: cpu_per_step_1280.unwrap_or(sa.cpu_s / f64::from(sum_a.steps.max(1)))
            / calls_per_step.max(1e-9),
        tokens_per_call,
        rpm: a.project_rpm,
        tpm: a.project_tpm,
        concurrency: f64::from(limit),
        parallel: a.project_parallel,
        cores: cores as f64,
    });
    println!(
        "  projection: {} episodes x {} calls at real latencies (mean {:.1} s per call by the measured mix), {:.0} tokens per call ({:.1} M in all), {} RPM, {} TPM, {} in flight, {} episodes at once, {} cores:",
        a.project_episodes,
        a.project_calls,
        mean_call_s,
        tokens_per_call,
        p.tokens / 1e6,
        a.project_rpm,
        a.project_tpm,
        limit,
        a.project_parallel,
        cores
    );
    let parts: Vec<String> = p
        .parts()
        .iter()
        .map(|(name, h)| format!("{name} {h:.2} h"))
        .collect();
    println!("    bounds: {} -> {} binds", parts.join(", "), p.binding());
    let over = p.wall_h / p.bound_h().max(1e-12);
    println!(
        "    simulated wall {:.2} h = {over:.2}x the largest bound (target <= {TARGET_PROJECTION_OVER_BOUND}x): {} (reference harness: ~150 h)",
        p.wall_h,
        verdict(over <= TARGET_PROJECTION_OVER_BOUND)
    );
    Ok(())
}
