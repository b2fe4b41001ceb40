//! Rasterizer tests: known pixels, watertight shared edges, near clipping, and the same views as
//! the ray caster on generated houses.

use super::NEAR_M;
use crate::render::Renderer;
use crate::render::tests::one_room_scene;
use crate::scene::generate::generate;
use crate::sim_world::Frame;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use scope_core::camera::PinholeIntrinsics;
use scope_core::config::{RenderConfig, RendererKind, ScopeConfig};
use scope_core::frame::{Point3, Pose, camera_pose};
use scope_core::isa::Isa;

fn renderers(scene: &crate::scene::SceneSpec) -> (Renderer, Renderer) {
    let ray = RenderConfig {
        renderer: RendererKind::Raycast,
        ..RenderConfig::default()
    };
    let raster = RenderConfig {
        renderer: RendererKind::Raster,
        ..RenderConfig::default()
    };
    (Renderer::new(scene, &ray), Renderer::new(scene, &raster))
}

fn render(r: &Renderer, pose: &Pose, k: &PinholeIntrinsics) -> Frame {
    let mut f = Frame::zeroed(*k);
    r.render(pose, k, f.buffers()).unwrap();
    f
}

/// Pixels whose 3×3 neighbourhood in `ids` holds more than one id: silhouette edges.
fn edge_mask(ids: &[u32], w: usize, h: usize) -> Vec<bool> {
    let mut edge = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let c = ids[y * w + x];
            'n: for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx >= 0
                        && ny >= 0
                        && (nx as usize) < w
                        && (ny as usize) < h
                        && ids[ny as usize * w + nx as usize] != c
                    {
                        edge[y * w + x] = true;
                        break 'n;
                    }
                }
            }
        }
    }
    edge
}

/// Depth within 1 cm and the same instance, over the pixels off silhouette edges.
struct Agreement {
    /// Pixels compared (off the edges, not nearer than the near plane in the ray caster's view).
    compared: usize,
    depth: f64,
    instance: f64,
    edges: f64,
}

fn agreement(a: &Frame, b: &Frame) -> Agreement {
    let (w, h) = (a.intrinsics.width as usize, a.intrinsics.height as usize);
    let edge = edge_mask(&a.instance, w, h);
    let (mut n, mut depth_ok, mut id_ok) = (0usize, 0usize, 0usize);
    // Pixels on silhouettes are excepted, and so are surfaces the ray caster (frame `a`) finds
    // nearer than the near plane, which the rasterizer clips by design.
    for (i, _) in edge
        .iter()
        .enumerate()
        .filter(|(i, e)| !**e && a.depth_m[*i] >= NEAR_M)
    {
        n += 1;
        depth_ok += usize::from((a.depth_m[i] - b.depth_m[i]).abs() <= 0.01);
        id_ok += usize::from(a.instance[i] == b.instance[i]);
    }
    Agreement {
        compared: n,
        depth: depth_ok as f64 / n.max(1) as f64,
        instance: id_ok as f64 / n.max(1) as f64,
        edges: edge.iter().filter(|e| **e).count() as f64 / (w * h) as f64,
    }
}

#[test]
fn a_room_rasterizes_as_it_ray_casts() {
    let scene = one_room_scene();
    let (ray, raster) = renderers(&scene);
    assert!(raster.rasterizes() && !ray.rasterizes());
    let k = PinholeIntrinsics::from_hfov(96, 72, 90.0).unwrap();
    let pose = camera_pose(&Point3::new(2.0, 0.0, 2.0), 0.4, 1.5, -0.3);
    let (a, b) = (render(&ray, &pose, &k), render(&raster, &pose, &k));
    let ag = agreement(&a, &b);
    assert!(
        ag.depth >= 0.999 && ag.instance >= 0.999,
        "{} {}",
        ag.depth,
        ag.instance
    );
    // Off the edges the colour is the ray caster's too (same hit point, normal, shading).
    let edge = edge_mask(&a.instance, 96, 72);
    let mut close = 0;
    for i in (0..96 * 72).filter(|i| !edge[*i]) {
        let d = (0..3)
            .map(|c| (a.rgb[3 * i + c] as i32 - b.rgb[3 * i + c] as i32).abs())
            .max();
        close += usize::from(d.unwrap_or(0) <= 2);
    }
    assert!(close as f64 / edge.iter().filter(|e| !**e).count() as f64 >= 0.99);
}

#[test]
fn nothing_is_drawn_behind_the_camera_or_beyond_the_range() {
    let scene = one_room_scene();
    let cfg = RenderConfig {
        renderer: RendererKind::Raster,
        max_range_m: 1.0,
        miss_depth_m: 0.0,
        ..RenderConfig::default()
    };
    let r = Renderer::new(&scene, &cfg);
    let k = PinholeIntrinsics::from_hfov(64, 48, 90.0).unwrap();
    let pose = camera_pose(&Point3::new(2.0, 0.0, 2.0), 0.4, 1.5, 0.0);
    let f = render(&r, &pose, &k);
    // Within 1 m only: every depth is a miss (0) or at most the range.
    assert!(f.depth_m.iter().all(|d| *d == 0.0 || *d <= 1.0 + 1e-4));
    assert!(
        f.instance
            .iter()
            .zip(&f.depth_m)
            .all(|(i, d)| (*i == 0) == (*d == 0.0))
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    /// A camera anywhere in the room, looking anywhere: the room is closed, so every pixel sees
    /// a surface (no crack between triangles lets a pixel through), and off the silhouettes the
    /// rasterizer agrees with the ray caster.
    #[test]
    fn closed_rooms_have_no_cracks(
        x in 0.6f32..3.4, z in 0.6f32..3.4, yaw in -3.1f32..3.1, tilt in -1.2f32..1.2,
        h in 0.3f32..2.2,
    ) {
        let scene = one_room_scene();
        let (ray, raster) = renderers(&scene);
        let k = PinholeIntrinsics::from_hfov(48, 40, 100.0).unwrap();
        let pose = camera_pose(&Point3::new(x, 0.0, z), yaw, h, tilt);
        let (a, b) = (render(&ray, &pose, &k), render(&raster, &pose, &k));
        let seen_a = a.instance.iter().filter(|i| **i != 0).count();
        let seen_b = b.instance.iter().filter(|i| **i != 0).count();
        prop_assert_eq!(seen_b, seen_a, "the ray caster sees {} pixels", seen_a);
        // A camera within the near plane's distance of a surface facing it (inside the room's
        // box, at its face) has every pixel excepted: then there is nothing to compare.
        let ag = agreement(&a, &b);
        if ag.compared > 0 {
            prop_assert!(ag.depth >= 0.99 && ag.instance >= 0.99, "{} {}", ag.depth, ag.instance);
        }
    }
}

/// The check: 20 poses in generated houses, both renderers: depth within 1 cm on at
/// least 99.5 % of the pixels and the same instance on at least 99 %, silhouette edges excepted.
/// The AVX2 build of the band drawing (where the CPU has it) writes the portable build's
/// bytes: colour, depth and instance ids, in generated houses from poses in every room.
#[test]
fn both_builds_draw_the_same_bytes() {
    let cfg = ScopeConfig::default();
    let scene = generate(11, &cfg.scene, &cfg.agent).unwrap();
    let (_, raster) = renderers(&scene);
    let k = PinholeIntrinsics::from_hfov(96, 80, 120.0).unwrap();
    for (i, room) in scene.rooms.iter().enumerate() {
        let [x, z] = room.rect.center();
        let pose = camera_pose(
            &Point3::new(x, scene.floor_y, z),
            i as f32 * 1.3,
            cfg.agent.camera_height_m,
            cfg.agent.camera_tilt_deg.to_radians(),
        );
        let fast = render(&raster, &pose, &k);
        let portable = Isa::portable_in(|| render(&raster, &pose, &k));
        assert_eq!(fast.rgb, portable.rgb, "room {i}: colour");
        assert_eq!(fast.instance, portable.instance, "room {i}: instance ids");
        let bits = |f: &Frame| f.depth_m.iter().map(|d| d.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&fast), bits(&portable), "room {i}: depth");
    }
}

#[test]
fn twenty_poses_in_generated_houses_agree_with_the_ray_caster() {
    let cfg = ScopeConfig::default();
    let k = PinholeIntrinsics::from_hfov(320, 320, cfg.agent.hfov_deg).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let mut worst_depth = 1.0f64;
    let mut worst_id = 1.0f64;
    let mut poses = 0;
    for seed in [3u64, 8] {
        let scene = generate(seed, &cfg.scene, &cfg.agent).unwrap();
        let (ray, raster) = renderers(&scene);
        for room in scene.rooms.iter().cycle().take(10) {
            let [cx, cz] = room.rect.center();
            let p = Point3::new(
                cx + rng.random_range(-0.4..0.4),
                scene.floor_y,
                cz + rng.random_range(-0.4..0.4),
            );
            let yaw = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
            let pose = camera_pose(
                &p,
                yaw,
                cfg.agent.camera_height_m,
                cfg.agent.camera_tilt_deg.to_radians(),
            );
            let (a, b) = (render(&ray, &pose, &k), render(&raster, &pose, &k));
            let ag = agreement(&a, &b);
            assert!(ag.edges < 0.2, "{} of the pixels are edges", ag.edges);
            worst_depth = worst_depth.min(ag.depth);
            worst_id = worst_id.min(ag.instance);
            poses += 1;
        }
    }
    assert_eq!(poses, 20);
    eprintln!("worst pose: depth within 1 cm on {worst_depth:.5}, same instance on {worst_id:.5}");
    assert!(worst_depth >= 0.995, "depth within 1 cm on {worst_depth}");
    assert!(worst_id >= 0.99, "same instance on {worst_id}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    /// A point in front of the camera projects inside the image exactly when it is on the inner
    /// side of all four frustum planes (away from the image border, where rounding decides).
    #[test]
    fn frustum_planes_bound_the_image(
        x in -6.0f32..6.0, y in -6.0f32..6.0, d in 0.05f32..5.0, hfov in 40.0f32..150.0,
        w in 8u32..200, h in 8u32..200,
    ) {
        let k = PinholeIntrinsics::from_hfov(w, h, hfov).unwrap();
        let q = [x, y, -d];
        let (u, v) = (k.cx + k.fx * x / d, k.cy - k.fy * y / d);
        let margin = 1e-3 * (w.max(h) as f32);
        let inside = u >= margin && u <= w as f32 - margin && v >= margin && v <= h as f32 - margin;
        let outside = u < -margin || u > w as f32 + margin || v < -margin || v > h as f32 + margin;
        let all = super::frustum_planes(&k)
            .iter()
            .all(|n| n[0] * q[0] + n[1] * q[1] + n[2] * q[2] >= 0.0);
        if inside {
            prop_assert!(all, "({u}, {v}) is in the image");
        }
        if outside {
            prop_assert!(!all, "({u}, {v}) is outside the image");
        }
    }
}

/// A wall whose far end lies just behind the camera: its two triangles' shared diagonal crosses
/// the near plane, and both must clip it at the same point, or a pixel at the centre of the view
/// falls between them (a crack the proptest above once found).
#[test]
fn an_edge_clipped_by_the_near_plane_leaves_no_crack() {
    let scene = one_room_scene();
    let (ray, raster) = renderers(&scene);
    let k = PinholeIntrinsics::from_hfov(48, 40, 100.0).unwrap();
    let pose = camera_pose(
        &Point3::new(2.110_699_2, 0.0, 2.323_829),
        1.043_578_1,
        1.228_655_9,
        -0.079_403_244,
    );
    let (a, b) = (render(&ray, &pose, &k), render(&raster, &pose, &k));
    let w = k.width as usize;
    let holes: Vec<_> = (0..k.pixel_count())
        .filter(|&i| b.instance[i] == 0)
        .map(|i| (i % w, i / w, a.instance[i]))
        .collect();
    assert!(
        a.instance.iter().all(|i| *i != 0),
        "the ray caster sees the room everywhere"
    );
    assert!(
        holes.is_empty(),
        "pixels (column, row, ray caster's instance) drawn as misses: {holes:?}"
    );
}
