//! The per-step CPU profile (issue 16): where a step's CPU goes, phase by phase, at 1280² and
//! 360², with the ray caster and with the rasterizer.
//!
//! Each configuration runs the same generated GOAT episodes through the real runtime (actors,
//! iceoryx2 channels, the in-process surrogate VLM with no latency) on the `serial` schedule.
//! The runtime's work is wrapped in phase spans ([`scope_core::phase`]: render, integrate,
//! detect, downscale, objects, occupancy, frontiers, planning, snapshots, frontier_images,
//! live_map, encode), and the bench makes phases run one at a time
//! ([`scope_core::phase::run_phases_one_at_a_time`]), so the process's CPU time
//! (`CLOCK_PROCESS_CPUTIME_ID`, all threads: rayon's too) and the allocations made while a phase
//! runs are that phase's. A `tracing` layer adds them up by phase; the process's CPU time over
//! the run gives the step's total, and "other" (actor messages, the agent's logic and prompts,
//! the surrogate, the record sink) is what the phases leave. Per step: milliseconds of CPU,
//! allocations, and megabytes allocated.
//!
//! Work outside the phases that runs while one is in progress (an actor's message handling)
//! is counted in that phase; it is small against the phases. The store writes one row per
//! episode, not per step: the bench times the SQLite insert of each configuration's records
//! separately.
//!
//! Run with `cargo bench --bench step` (about 3 minutes).
#![allow(clippy::unwrap_used, clippy::expect_used)] // a bench fails loudly on a broken setup

use scope_core::config::{RendererKind, Schedule, ScopeConfig};
use scope_core::phase::{PHASES, TARGET};
use scope_runtime::driver::NoProgress;
use scope_runtime::record::EpisodeRecord;
use scope_runtime::scheduler::{RunPlan, run};
use scope_runtime::spec::{Benchmark, generated};
use scope_runtime::throughput::process_cpu_s;
use std::alloc::{GlobalAlloc, Layout, System};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use tracing::span::{Attributes, Id};
use tracing::{Subscriber, field::Visit};
use tracing_subscriber::layer::{Context, Layer};
use tracing_subscriber::prelude::*;
use tracing_subscriber::registry::LookupSpan;

/// The system allocator, counting allocations and bytes.
struct Counting;

static ALLOCS: AtomicU64 = AtomicU64::new(0);
static BYTES: AtomicU64 = AtomicU64::new(0);
/// Allocations of exactly a frame plane's size (see [`PIXELS`]), and the largest allocation.
static PLANES: AtomicU64 = AtomicU64::new(0);
static LARGEST: AtomicU64 = AtomicU64::new(0);
/// Pixels of the views being profiled: a plane is 3 (RGB) or 4 (RGBA, depth, instance) bytes a
/// pixel. 0: not counting.
static PIXELS: AtomicU64 = AtomicU64::new(0);

/// Counts an allocation of `size` bytes when it is a frame plane's size.
#[inline]
fn note_size(size: usize) {
    let (size, n) = (size as u64, PIXELS.load(Ordering::Relaxed));
    if n == 0 {
        return;
    }
    LARGEST.fetch_max(size, Ordering::Relaxed);
    if size == 3 * n || size == 4 * n {
        PLANES.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(layout.size() as u64, Ordering::Relaxed);
        note_size(layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(
            new_size.saturating_sub(layout.size()) as u64,
            Ordering::Relaxed,
        );
        if new_size > layout.size() {
            note_size(new_size);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// What a phase added up to.
#[derive(Clone, Copy, Debug, Default)]
struct Totals {
    seconds: f64,
    allocs: u64,
    bytes: u64,
    spans: u64,
}

/// Per-span state kept in the span's extensions: the phase, and at entry the process CPU time
/// (seconds) and the allocation counters.
struct Open {
    name: &'static str,
    started: Option<(f64, u64, u64)>,
}

/// CPU time of the whole process (all threads), seconds.
fn process_cpu() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec to write; the clock id is a constant.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return 0.0;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Adds up the phase spans' time and allocations by phase name.
#[derive(Clone, Default)]
struct PhaseLayer {
    totals: Arc<Mutex<BTreeMap<&'static str, Totals>>>,
}

struct NameOf(Option<&'static str>);

impl Visit for NameOf {
    fn record_str(&mut self, field: &tracing::field::Field, value: &str) {
        if field.name() == "name" {
            self.0 = PHASES.iter().copied().find(|p| *p == value);
        }
    }
    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
        if field.name() == "name" {
            let s = format!("{value:?}");
            let s = s.trim_matches('"');
            self.0 = PHASES.iter().copied().find(|p| *p == s);
        }
    }
}

impl<S: Subscriber + for<'a> LookupSpan<'a>> Layer<S> for PhaseLayer {
    fn on_new_span(&self, attrs: &Attributes<'_>, id: &Id, ctx: Context<'_, S>) {
        if attrs.metadata().target() != TARGET {
            return;
        }
        let mut name = NameOf(None);
        attrs.record(&mut name);
        if let (Some(name), Some(span)) = (name.0, ctx.span(id)) {
            span.extensions_mut().insert(Open {
                name,
                started: None,
            });
        }
    }

    fn on_enter(&self, id: &Id, ctx: Context<'_, S>) {
        if let Some(span) = ctx.span(id)
            && let Some(open) = span.extensions_mut().get_mut::<Open>()
        {
            open.started = Some((
                process_cpu(),
                ALLOCS.load(Ordering::Relaxed),
                BYTES.load(Ordering::Relaxed),
            ));
        }
    }

    fn on_exit(&self, id: &Id, ctx: Context<'_, S>) {
        let Some(span) = ctx.span(id) else {
            return;
        };
        let mut ext = span.extensions_mut();
        let Some(open) = ext.get_mut::<Open>() else {
            return;
        };
        let Some((t0, a0, b0)) = open.started.take() else {
            return;
        };
        let mut totals = self.totals.lock().unwrap();
        let t = totals.entry(open.name).or_default();
        t.seconds += (process_cpu() - t0).max(0.0);
        t.allocs += ALLOCS.load(Ordering::Relaxed).saturating_sub(a0);
        t.bytes += BYTES.load(Ordering::Relaxed).saturating_sub(b0);
        t.spans += 1;
    }
}

/// One configuration's profile.
struct Profile {
    label: String,
    steps: u64,
    views: u64,
    cpu_s: f64,
    allocs: u64,
    bytes: u64,
    phases: BTreeMap<&'static str, Totals>,
    store_ms_per_episode: f64,
    /// Allocations of a frame plane's size over the run, and the largest allocation (bytes).
    large: (u64, u64),
}

fn profile(
    layer: &PhaseLayer,
    base: &ScopeConfig,
    size: u32,
    renderer: RendererKind,
    episodes: usize,
) -> Profile {
    let mut cfg = base.clone();
    cfg.agent.image_width = size;
    cfg.agent.image_height = size;
    cfg.render.renderer = renderer;
    cfg.validate().unwrap();
    let label = format!(
        "{size}² {}",
        match renderer {
            RendererKind::Raycast => "ray caster",
            RendererKind::Raster => "rasterizer",
        }
    );
    eprintln!("step profile: {label} ...");
    let mut specs = generated(Benchmark::Goat, episodes, 5, &cfg).unwrap();
    for s in &mut specs {
        s.subtasks.truncate(1);
    }
    let plan = RunPlan {
        cfg: Arc::new(cfg.clone()),
        seed: 5,
        prefix: format!("scopestep_{}_{size}_{renderer:?}", std::process::id()),
    };
    layer.totals.lock().unwrap().clear();
    // Frame copies: allocations the size of one of a view's planes.
    PIXELS.store(u64::from(size) * u64::from(size), Ordering::Relaxed);
    PLANES.store(0, Ordering::Relaxed);
    LARGEST.store(0, Ordering::Relaxed);
    let (a0, b0) = (
        ALLOCS.load(Ordering::Relaxed),
        BYTES.load(Ordering::Relaxed),
    );
    let cpu0 = process_cpu_s().unwrap_or(0.0);
    let vlm = cfg.vlm.clone();
    let out = run(
        specs,
        &plan,
        move || scope_vlm::Gateway::from_config(&vlm).map_err(|e| e.to_string()),
        Arc::new(NoProgress),
        &mut |_r: &EpisodeRecord| Ok(()),
    )
    .unwrap();
    let cpu_s = process_cpu_s().unwrap_or(0.0) - cpu0;
    let (allocs, bytes) = (
        ALLOCS.load(Ordering::Relaxed) - a0,
        BYTES.load(Ordering::Relaxed) - b0,
    );
    let large = (
        PLANES.load(Ordering::Relaxed),
        LARGEST.load(Ordering::Relaxed),
    );
    PIXELS.store(0, Ordering::Relaxed);
    let _ = scope_runtime::transport::remove_leftovers(&plan.prefix);
    let phases = layer.totals.lock().unwrap().clone();
    let steps: u64 = out.episodes.iter().map(|e| u64::from(e.steps)).sum();
    let views = phases.get("render").map_or(0, |t| t.spans);
    let store_ms_per_episode = store_ms(&out.episodes, &cfg);
    Profile {
        label,
        steps,
        views,
        cpu_s,
        allocs,
        bytes,
        phases,
        store_ms_per_episode,
        large,
    }
}

/// Milliseconds per episode to commit the records to a fresh SQLite store (one transaction
/// each, as the eval sink does).
fn store_ms(episodes: &[EpisodeRecord], cfg: &ScopeConfig) -> f64 {
    let dir = tempfile::tempdir().unwrap();
    let mut store = scope_eval::store::Store::open(dir.path().join("step.db")).unwrap();
    let toml = toml::to_string(cfg).unwrap();
    let row = scope_eval::store::RunRow::new("step-profile", toml, 5, "scope", Benchmark::Goat);
    store.create_run(&row).unwrap();
    let t = Instant::now();
    for e in episodes {
        store
            .record_episode("step-profile", e, &e.exchanges)
            .unwrap();
    }
    t.elapsed().as_secs_f64() * 1e3 / episodes.len().max(1) as f64
}

fn print(p: &Profile) {
    let steps = p.steps.max(1) as f64;
    let cpu_ms = p.cpu_s * 1e3 / steps;
    println!();
    println!(
        "{}: {} steps, {:.1} views per step; CPU per step {:.1} ms (process CPU ÷ steps); \
         {:.0} allocations and {:.1} MB allocated per step",
        p.label,
        p.steps,
        p.views as f64 / steps,
        cpu_ms,
        p.allocs as f64 / steps,
        p.bytes as f64 / steps / 1e6,
    );
    println!(
        "  {:<16} {:>10} {:>8} {:>12} {:>10}",
        "phase", "CPU ms/step", "share", "allocs/step", "MB/step"
    );
    let mut sum = 0.0;
    for name in PHASES {
        let t = p.phases.get(name).copied().unwrap_or_default();
        let ms = t.seconds * 1e3 / steps;
        sum += ms;
        println!(
            "  {:<16} {:>10.2} {:>7.1}% {:>12.0} {:>10.2}",
            name,
            ms,
            100.0 * ms / cpu_ms.max(1e-9),
            t.allocs as f64 / steps,
            t.bytes as f64 / steps / 1e6,
        );
    }
    let other = (cpu_ms - sum).max(0.0);
    println!(
        "  {:<16} {:>10.2} {:>7.1}%   (actor messages, agent logic and prompts, surrogate VLM)",
        "other",
        other,
        100.0 * other / cpu_ms.max(1e-9)
    );
    println!(
        "  {:<16} {:>10.2}            per episode (one SQLite transaction), not per step",
        "store write", p.store_ms_per_episode
    );
    let (planes, largest) = p.large;
    println!(
        "  allocations of a frame plane's size (RGB, RGBA, depth or instance) over the run's {} \
         steps, episode set-up included: {} ({:.1} per step); the largest allocation {:.2} MB",
        p.steps,
        planes,
        planes as f64 / steps,
        largest as f64 / 1e6,
    );
}

fn main() {
    scope_core::phase::run_phases_one_at_a_time();
    let layer = PhaseLayer::default();
    let filter =
        tracing_subscriber::filter::Targets::new().with_target(TARGET, tracing::Level::DEBUG);
    tracing_subscriber::registry()
        .with(layer.clone().with_filter(filter))
        .init();
    let mut base = ScopeConfig::default();
    base.runtime.schedule = Schedule::Serial;
    base.vlm.surrogate.time_scale = 0.0;
    base.runtime.step_budget_min = 8;
    base.runtime.step_budget_area_factor = 0.0;
    println!(
        "per-step CPU profile: 2 generated GOAT episodes (1 subtask, ≤ 8 steps) per configuration, \
         serial schedule, phases one at a time, surrogate VLM without latency, {} cores",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    let mut all = Vec::new();
    for size in [1280u32, 360] {
        for renderer in [RendererKind::Raycast, RendererKind::Raster] {
            let p = profile(&layer, &base, size, renderer, 2);
            print(&p);
            all.push(p);
        }
    }
    println!();
    for size in ["1280", "360"] {
        let cpu = |r: &str| {
            all.iter()
                .find(|p| p.label.starts_with(size) && p.label.ends_with(r))
                .map(|p| p.cpu_s * 1e3 / p.steps.max(1) as f64)
                .unwrap_or(f64::NAN)
        };
        let (ray, raster) = (cpu("caster"), cpu("rasterizer"));
        let planes: u64 = all
            .iter()
            .filter(|p| p.label.starts_with(size))
            .map(|p| p.large.0)
            .sum();
        println!(
            "{size}²: CPU per step {ray:.0} ms ray cast, {raster:.0} ms rasterized (x{:.1}){}",
            ray / raster,
            if size == "1280" {
                format!(
                    "; target ≤ 150 ms at 1280²: {}; frame-plane allocations {planes} \
                     (target: none per step): {}",
                    if raster <= 150.0 { "met" } else { "NOT met" },
                    if planes == 0 { "met" } else { "NOT met" }
                )
            } else {
                format!("; frame-plane allocations {planes}")
            }
        );
    }
}
