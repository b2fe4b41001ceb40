//! Render throughput: a generated house rendered at 320² and 1280² with HFOV 120° from camera
//! poses inside its rooms (1.5 m high, the configured tilt), on all rayon threads and on one,
//! by the ray caster and by the rasterizer (`render.renderer`).
//!
//! Prints, per renderer and size, Mrays/s (pixels/s), per core, the speed-up over a
//! single-threaded baseline of the same renders measured in the same run (ray caster target:
//! ≥ 4 Mrays/s per core), the CPU per view (the single-thread time), and the rasterizer against
//! the ray caster (target: a 1280² RGB + depth + instance view ≤ 10 ms of CPU); then runs the
//! criterion benchmarks (throughput in pixels). Run with `cargo bench --bench render`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a bench fails loudly on a broken setup

use criterion::{Criterion, Throughput};
use scope_core::camera::PinholeIntrinsics;
use scope_core::config::ScopeConfig;
use scope_core::frame::{Point3, Pose, camera_pose};
use scope_sim::render::Renderer;
use scope_sim::scene::generate::generate;
use scope_sim::sim_world::Frame;
use std::hint::black_box;
use std::time::{Duration, Instant};

/// Renders every pose once.
fn render_all(r: &Renderer, poses: &[Pose], k: &PinholeIntrinsics, b: &mut Frame) {
    for p in poses {
        r.render(p, k, b.buffers()).unwrap();
        black_box(&b.instance);
    }
}

/// Rays per second of `render_all`, repeated for at least `min` (after one warm-up pass).
fn rays_per_s(
    r: &Renderer,
    poses: &[Pose],
    k: &PinholeIntrinsics,
    b: &mut Frame,
    min: Duration,
) -> f64 {
    render_all(r, poses, k, b);
    let start = Instant::now();
    let mut passes = 0u32;
    while start.elapsed() < min || passes == 0 {
        render_all(r, poses, k, b);
        passes += 1;
    }
    let rays = k.pixel_count() as f64 * poses.len() as f64 * passes as f64;
    rays / start.elapsed().as_secs_f64()
}

fn main() {
    let cfg = ScopeConfig::default();
    let seed = 7;
    let scene = generate(seed, &cfg.scene, &cfg.agent).expect("the default house generates");
    // Each renderer named explicitly: the configured default is not the baseline.
    let ray_cfg = scope_core::config::RenderConfig {
        renderer: scope_core::config::RendererKind::Raycast,
        ..cfg.render.clone()
    };
    let renderer = Renderer::new(&scene, &ray_cfg);
    assert!(!renderer.rasterizes(), "the baseline ray casts");
    let raster_cfg = scope_core::config::RenderConfig {
        renderer: scope_core::config::RendererKind::Raster,
        ..cfg.render.clone()
    };
    let raster = Renderer::new(&scene, &raster_cfg);
    // One camera per room (up to four), at the room's centre, facing the four ways in turn.
    let poses: Vec<Pose> = scene
        .rooms
        .iter()
        .take(4)
        .enumerate()
        .map(|(i, room)| {
            let [x, z] = room.rect.center();
            camera_pose(
                &Point3::new(x, scene.floor_y, z),
                i as f32 * std::f32::consts::FRAC_PI_2,
                cfg.agent.camera_height_m,
                cfg.agent.camera_tilt_deg.to_radians(),
            )
        })
        .collect();
    let threads = rayon::current_num_threads();
    let single = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool");
    println!(
        "render bench: house {} ({} rooms, {} objects, {} shapes), {} poses, {threads} rayon threads",
        scene.scene_id,
        scene.rooms.len(),
        scene.objects.len(),
        renderer.world().len(),
        poses.len(),
    );

    let mut c = Criterion::default().configure_from_args();
    for size in [320u32, 1280] {
        let k = PinholeIntrinsics::from_hfov(size, size, 120.0).unwrap();
        let mut b = Frame::zeroed(k);
        let min = Duration::from_millis(if size > 500 { 1500 } else { 600 });
        let mut cpu_ms = [0.0f64; 2];
        for (i, (name, r)) in [("ray caster", &renderer), ("rasterizer", &raster)]
            .into_iter()
            .enumerate()
        {
            let par = rays_per_s(r, &poses, &k, &mut b, min);
            let one = single.install(|| rays_per_s(r, &poses, &k, &mut b, min));
            cpu_ms[i] = k.pixel_count() as f64 / one * 1e3;
            println!(
                "{size}x{size} {name}: {:.2} Mpx/s on {threads} threads = {:.2} Mpx/s per core; \
                 single-thread {:.2} Mpx/s; speed-up x{:.2}; {:.1} ms per view, {:.1} ms of CPU \
                 per view (single thread){}",
                par / 1e6,
                par / 1e6 / threads as f64,
                one / 1e6,
                par / one,
                k.pixel_count() as f64 / par * 1e3,
                cpu_ms[i],
                if i == 0 {
                    " (target >= 4 Mrays/s per core)"
                } else {
                    ""
                },
            );
        }
        println!(
            "{size}x{size}: the rasterizer takes {:.1} ms of CPU per view against the ray \
             caster's {:.1} ms: x{:.1}{}",
            cpu_ms[1],
            cpu_ms[0],
            cpu_ms[0] / cpu_ms[1],
            if size == 1280 {
                format!(
                    "; target <= 10 ms of CPU per 1280² view: {}",
                    if cpu_ms[1] <= 10.0 { "met" } else { "NOT met" }
                )
            } else {
                String::new()
            },
        );

        let mut g = c.benchmark_group(format!("render_{size}"));
        g.throughput(Throughput::Elements(
            k.pixel_count() as u64 * poses.len() as u64,
        ));
        g.sample_size(10);
        g.measurement_time(Duration::from_secs(if size > 500 { 6 } else { 3 }));
        g.bench_function("parallel", |bench| {
            bench.iter(|| render_all(&renderer, &poses, &k, &mut b))
        });
        g.bench_function("single_thread", |bench| {
            bench.iter(|| single.install(|| render_all(&renderer, &poses, &k, &mut b)))
        });
        g.bench_function("raster_parallel", |bench| {
            bench.iter(|| render_all(&raster, &poses, &k, &mut b))
        });
        g.bench_function("raster_single_thread", |bench| {
            bench.iter(|| single.install(|| render_all(&raster, &poses, &k, &mut b)))
        });
        g.finish();
    }
    c.final_summary();
}
