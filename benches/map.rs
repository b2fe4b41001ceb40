//! Mapping benchmarks (crate `scope-map`): integrating one 1280² depth frame (target ≤ 15 ms on
//! one core; also on 2 rayon threads, with the ratio), a frontier update on a 20 × 20 m map
//! (target ≤ 5 ms), and the peak memory of a 50-step episode at 1280² (the map keeps no
//! full-resolution frame after integration: only the voxels, the object memory and frame images
//! at the VLM resolution, 360²).
//!
//! The figures are printed first, then the criterion benchmarks run. Run with
//! `cargo bench --bench map`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a bench fails loudly on a broken setup

use criterion::{BatchSize, Criterion, Throughput};
use rand_chacha::rand_core::SeedableRng;
use scope_core::config::ScopeConfig;
use scope_core::frame::{AgentState, camera_pose, yaw_towards};
use scope_core::world::World;
use scope_core::{InstanceId, PinholeIntrinsics, Point3, Pose};
use scope_map::detection::Detector;
use scope_map::frontier::FrontierTracker;
use scope_map::grid::{Cell, GridWindow};
use scope_map::objects::ObjectMemory;
use scope_map::planning::PlanningGrid;
use scope_map::snapshots::{cluster_snapshots, downscale_rgb};
use scope_map::volume::{FreeSpaceMap, OccupancyGrid};
use scope_sim::sim_world::{Frame, SimWorld};
use std::alloc::{GlobalAlloc, Layout, System};
use std::collections::HashMap;
use std::hint::black_box;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// The system allocator, counting live and peak bytes.
struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator unchanged; only counts sizes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: same contract as the caller's.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let now = LIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: same contract as the caller's.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            if new_size >= layout.size() {
                let now = LIVE.fetch_add(new_size - layout.size(), Ordering::Relaxed)
                    + (new_size - layout.size());
                PEAK.fetch_max(now, Ordering::Relaxed);
            } else {
                LIVE.fetch_sub(layout.size() - new_size, Ordering::Relaxed);
            }
        }
        p
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

fn mb(b: usize) -> f64 {
    b as f64 / (1024.0 * 1024.0)
}

/// A 1280² frame of a generated house, rendered from a room's centre.
struct Scene {
    world: SimWorld,
    cfg: ScopeConfig,
    start: Point3,
}

fn scene() -> Scene {
    let cfg = ScopeConfig::default();
    let spec = scope_sim::scene::generate::generate(3, &cfg.scene, &cfg.agent).unwrap();
    let world = SimWorld::new(spec, &cfg).unwrap();
    let nav = world.nav();
    let labels = nav.components();
    let best = (1..=nav.component_count() as u32)
        .max_by_key(|l| nav.component_cells(*l))
        .unwrap();
    let cells: Vec<usize> = (0..labels.len()).filter(|i| labels[*i] == best).collect();
    let mid = cells[cells.len() / 2];
    let start = nav.cell_center(mid % nav.width(), mid / nav.width());
    Scene { world, cfg, start }
}

/// Renders `pose` into the reused frame.
fn render_into(frame: &mut Frame, w: &SimWorld, pose: &Pose, k: &PinholeIntrinsics) {
    w.render(pose, k, frame.buffers()).unwrap();
}

/// Mean time of `f` over at least `min` (after one warm-up call).
fn time(min: Duration, mut f: impl FnMut()) -> Duration {
    f();
    let t = Instant::now();
    let mut n = 0u32;
    while t.elapsed() < min || n < 5 {
        f();
        n += 1;
    }
    t.elapsed() / n
}

/// A 20 × 20 m occupancy grid: four rooms with doors, explored in the agent's room.
fn synthetic_20m() -> (OccupancyGrid, Point3) {
    let window = GridWindow {
        min: Cell::new(0, 0),
        width: 200,
        depth: 200,
        cell_m: 0.1,
    };
    let n = window.len();
    let wall = |c: Cell| {
        let on_wall = c.x % 100 == 0 || c.z % 100 == 0 || c.x == 199 || c.z == 199;
        let door = (c.x % 100 == 0 && (45..55).contains(&(c.z % 100)))
            || (c.z % 100 == 0 && (45..55).contains(&(c.x % 100)));
        on_wall && !(door && c.x > 0 && c.z > 0 && c.x < 199 && c.z < 199)
    };
    let navigable: Vec<bool> = (0..n).map(|i| !wall(window.cell(i))).collect();
    let explored: Vec<bool> = (0..n)
        .map(|i| {
            let c = window.cell(i);
            let d = ((c.x - 50) as f32).hypot((c.z - 50) as f32);
            d < 45.0 || (c.x < 100 && c.z < 100 && c.x > 20)
        })
        .collect();
    let agent = Point3::new(5.0, 0.0, 5.0);
    (
        OccupancyGrid {
            window,
            island: navigable.clone(),
            navigable,
            explored,
            agent_cell: Cell::new(50, 50),
            floor_y: 0.0,
        },
        agent,
    )
}

/// A 50-step nearest-frontier episode at 1280² with the whole perception pipeline (integration,
/// detection, object memory, snapshot clustering, frontier snapshots as 360² images); returns
/// (peak bytes above the baseline, bytes still held above the baseline, bytes held by the map
/// and memory, frames integrated).
fn episode_memory(s: &Scene) -> (usize, usize, usize, usize, Duration) {
    let cfg = &s.cfg;
    let k = PinholeIntrinsics::from_hfov(
        cfg.agent.image_width,
        cfg.agent.image_height,
        cfg.agent.hfov_deg,
    )
    .unwrap();
    let lookup: HashMap<InstanceId, String> = s
        .world
        .scene()
        .objects
        .iter()
        .map(|o| (o.instance, o.category.clone()))
        .collect();
    let mut frame = Frame::zeroed(k);
    let base = LIVE.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    let t0 = Instant::now();
    let mut agent = AgentState {
        position: s.start,
        yaw_rad: 0.0,
    };
    let mut map = FreeSpaceMap::new(&cfg.map, &cfg.agent, &agent.position).unwrap();
    let mut tracker = FrontierTracker::new(&cfg.map.frontier);
    let detector = Detector::new(&cfg.map.detection);
    let mut memory = ObjectMemory::new(cfg.map.detection.point_grid_m);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.map.detection.seed);
    let tilt = cfg.agent.camera_tilt_deg.to_radians();
    let size = cfg.map.snapshot.image_size;
    let mut frames = 0;
    let mut frontier_images = Vec::new();
    for step in 0..50u32 {
        let offsets: &[f32] = if step == 0 {
            &[-120.0, -80.0, -40.0, 40.0, 80.0, 120.0, 0.0]
        } else {
            &[-60.0, 60.0, 0.0]
        };
        for off in offsets {
            let pose = agent.camera_pose(cfg.agent.camera_height_m, off.to_radians(), tilt);
            render_into(&mut frame, &s.world, &pose, &k);
            map.integrate(&frame.depth_m, &k, &pose).unwrap();
            let dets = detector
                .detect(
                    &frame.instance,
                    &frame.depth_m,
                    &k,
                    &pose,
                    &lookup,
                    &mut rng,
                )
                .unwrap();
            let img = (!dets.is_empty())
                .then(|| downscale_rgb(&frame.rgb, 3, k.width, k.height, size).unwrap());
            memory.add_frame(step, pose, &dets, img);
            frames += 1;
        }
        black_box(cluster_snapshots(&memory, &cfg.map.snapshot));
        let occ = map.occupancy(&agent.position);
        let update = tracker.update(&occ, &agent.position, step);
        let sk = PinholeIntrinsics::from_hfov(size, size, cfg.agent.hfov_deg).unwrap();
        for req in &update.snapshot_requests {
            let st = AgentState {
                position: req.position,
                yaw_rad: req.yaw_rad,
            };
            let mut f = Frame::zeroed(sk);
            render_into(
                &mut f,
                &s.world,
                &st.camera_pose(cfg.agent.camera_height_m, 0.0, tilt),
                &sk,
            );
            let img = image::RgbImage::from_raw(size, size, f.rgb).unwrap();
            frontier_images.push(img.as_raw().len());
            tracker.attach_image(req.frontier, std::sync::Arc::new(img));
        }
        let pg = PlanningGrid::build(&occ, &cfg.map.planning);
        let Ok(field) = pg.distances_from(&agent.position) else {
            break;
        };
        let Some((_, goal)) = tracker
            .frontiers()
            .iter()
            .filter_map(|f| {
                let c = pg.snap(&f.nav_point)?;
                Some((field.distance(c)?, c))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
        else {
            break;
        };
        let path = pg.path_in(&field, &agent.position, goal).unwrap();
        let target = path.step_target(cfg.agent.max_hop_m);
        if let Ok(out) = s
            .world
            .move_towards(&agent.position, &target, cfg.agent.max_hop_m)
        {
            if (target - agent.position).norm() > 1e-3 {
                agent.yaw_rad = yaw_towards(&agent.position, &target);
            }
            agent.position = out.position;
        }
        map.mark_explored_near(&agent.position);
    }
    let elapsed = t0.elapsed();
    let peak = PEAK.load(Ordering::Relaxed) - base;
    let held = LIVE.load(Ordering::Relaxed).saturating_sub(base);
    let frontier_bytes: usize = tracker
        .frontiers()
        .iter()
        .filter_map(|f| f.image.as_ref())
        .map(|i| i.as_raw().len())
        .sum();
    let own = map.heap_bytes() + memory.image_bytes() + frontier_bytes;
    black_box(frontier_images.len());
    black_box((&map, &memory, &tracker));
    drop(frame);
    (peak, held, own, frames, elapsed)
}

fn main() {
    let s = scene();
    let cfg = &s.cfg;
    let k = PinholeIntrinsics::from_hfov(1280, 1280, cfg.agent.hfov_deg).unwrap();
    let pose = camera_pose(
        &s.start,
        0.7,
        cfg.agent.camera_height_m,
        cfg.agent.camera_tilt_deg.to_radians(),
    );
    let mut frame = Frame::zeroed(k);
    render_into(&mut frame, &s.world, &pose, &k);
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    // Every timed integration goes into a fresh (empty) map, cloned outside the timing.
    let empty = FreeSpaceMap::new(&cfg.map, &cfg.agent, &s.start).unwrap();
    let mut map = empty.clone();
    let stats = map.integrate(&frame.depth_m, &k, &pose).unwrap();
    let min = Duration::from_secs(2);
    let fresh = |pool: &rayon::ThreadPool| {
        let mut total = Duration::ZERO;
        let mut n = 0u32;
        while total < min || n < 5 {
            let mut m = empty.clone();
            let t = Instant::now();
            pool.install(|| black_box(m.integrate(&frame.depth_m, &k, &pose).unwrap()));
            total += t.elapsed();
            n += 1;
        }
        total / n
    };
    let t1 = fresh(&one);
    let t2 = fresh(&two);
    println!(
        "integrate 1280² depth frame: {} columns in the frustum's footprint, {} voxels tested",
        stats.columns, stats.voxel_tests
    );
    println!(
        "  1 core:  {:.2} ms (target ≤ 15 ms)   2 cores: {:.2} ms   speed-up {:.2}×",
        t1.as_secs_f64() * 1e3,
        t2.as_secs_f64() * 1e3,
        t1.as_secs_f64() / t2.as_secs_f64()
    );
    // Baseline measured in the same run: the reference's way, projecting every voxel of the map
    // into the image (here the 24 × 24 m map around the start, one core).
    let win = *empty.window();
    let layers = empty.layers();
    let v = cfg.map.voxel_m;
    let y0 = empty.floor_y() + cfg.map.min_height_m;
    let inv = pose.inverse();
    let brute = || {
        let mut carved = 0usize;
        for i in 0..win.len() {
            let c = win.cell(i);
            for l in 0..layers {
                let p = c.center(v, y0 + (l as f32 + 0.5) * v);
                let pc = inv * p;
                if let Some((pu, pv)) = k.project(&pc.coords)
                    && pu >= 0.0
                    && pv >= 0.0
                    && pu < k.width as f32
                    && pv < k.height as f32
                {
                    let d = frame.depth_m[pv as usize * k.width as usize + pu as usize];
                    let z = -pc.z;
                    if d > 0.0 && z < cfg.map.max_range_m && z < d - v {
                        carved += 1;
                    }
                }
            }
        }
        carved
    };
    let tb = one.install(|| {
        time(min, || {
            black_box(brute());
        })
    });
    println!(
        "  baseline, per-voxel projection over the {}×{} m map ({} k voxels, 1 core): {:.2} ms → the frustum carve is {:.1}× faster",
        (win.width as f32 * v) as u32,
        (win.depth as f32 * v) as u32,
        win.len() * layers / 1000,
        tb.as_secs_f64() * 1e3,
        tb.as_secs_f64() / t1.as_secs_f64()
    );

    let (occ, agent) = synthetic_20m();
    let tf_fresh = time(min, || {
        let mut t = FrontierTracker::new(&cfg.map.frontier);
        black_box(t.update(&occ, &agent, 0));
    });
    let mut tracker = FrontierTracker::new(&cfg.map.frontier);
    let first = tracker.update(&occ, &agent, 0);
    let tf_tracked = time(min, || {
        black_box(tracker.update(&occ, &agent, 1));
    });
    let tp = time(min, || {
        let pg = PlanningGrid::build(&occ, &cfg.map.planning);
        black_box(pg.distances_from(&agent).unwrap());
    });
    println!(
        "frontier update, 20 × 20 m map (200² cells, {} frontiers): fresh {:.2} ms, tracked {:.2} ms (target ≤ 5 ms); planning grid + Dijkstra {:.2} ms",
        first.added.len(),
        tf_fresh.as_secs_f64() * 1e3,
        tf_tracked.as_secs_f64() * 1e3,
        tp.as_secs_f64() * 1e3
    );

    let (peak, held, own, frames, elapsed) = episode_memory(&s);
    let full_frame = 1280 * 1280 * (3 + 4 + 4);
    println!(
        "50-step episode at 1280² ({frames} frames, {:.1} s): peak {:.1} MB above the baseline (which holds the one reused 1280² frame buffer), {:.1} MB held at the end, of which {:.1} MB voxel columns + 360² images; one full-resolution frame is {:.1} MB",
        elapsed.as_secs_f64(),
        mb(peak),
        mb(held),
        mb(own),
        mb(full_frame)
    );

    let mut c = Criterion::default()
        .configure_from_args()
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    let mut g = c.benchmark_group("map");
    g.throughput(Throughput::Elements(k.pixel_count() as u64));
    for (name, pool) in [
        ("integrate_1280_1core", &one),
        ("integrate_1280_2cores", &two),
    ] {
        g.bench_function(name, |b| {
            b.iter_batched(
                || empty.clone(),
                |mut m| pool.install(|| black_box(m.integrate(&frame.depth_m, &k, &pose).unwrap())),
                BatchSize::LargeInput,
            )
        });
    }
    g.throughput(Throughput::Elements(occ.window.len() as u64));
    g.bench_function("frontier_update_20m_fresh", |b| {
        b.iter(|| {
            let mut t = FrontierTracker::new(&cfg.map.frontier);
            black_box(t.update(&occ, &agent, 0))
        })
    });
    g.finish();
    c.final_summary();
}
