//! Renderer tests: known pixels, shading, textures, bad input, PNG output.

use super::texture::{floor_i, round_u8, texture};
use super::*;
use crate::scene::{
    Color, Material, ObjectSpec, Rect, RoomSpec, RoomType, SCENE_FORMAT_VERSION, StructureKind,
    StructureSpec,
};
use crate::shapes::{Primitive, scene_parts};
use proptest::prelude::*;
use scope_core::config::RendererKind;
use scope_core::frame::{Point3, camera_pose};
use scope_core::ids::{InstanceId, RoomId, SceneId};

/// One 6 m × 6 m room (x, z ∈ [0, 6]) with walls 0.1 m thick centred on its borders, a floor
/// and a ceiling at 2.6 m, and one 1 m box (instance 100, an unknown category so it is one
/// box) centred at (3, 1.5, 2).
pub(crate) fn one_room_scene() -> SceneSpec {
    let color = |rgb| Color {
        name: "grey".into(),
        rgb,
    };
    let mut structure = Vec::new();
    let mut add = |kind, min, max, material| {
        let instance = InstanceId(structure.len() as u32 + 1);
        structure.push(StructureSpec {
            instance,
            kind,
            room: Some(RoomId(0)),
            min,
            max,
            color: color([200, 200, 190]),
            material,
        });
    };
    use Material::*;
    use StructureKind::*;
    add(Floor, [0.0, -0.1, 0.0], [6.0, 0.0, 6.0], Tile);
    add(Ceiling, [0.0, 2.6, 0.0], [6.0, 2.7, 6.0], Plaster);
    add(Wall, [-0.05, 0.0, -0.05], [6.05, 2.6, 0.05], Plaster);
    add(Wall, [-0.05, 0.0, 5.95], [6.05, 2.6, 6.05], Plaster);
    add(Wall, [-0.05, 0.0, 0.05], [0.05, 2.6, 5.95], Plaster);
    add(Wall, [5.95, 0.0, 0.05], [6.05, 2.6, 5.95], Plaster);
    SceneSpec {
        format_version: SCENE_FORMAT_VERSION,
        scene_id: SceneId("test-room".into()),
        seed: 0,
        floor_y: 0.0,
        wall_height_m: 2.6,
        bounds: Rect {
            min: [0.0, 0.0],
            max: [6.0, 6.0],
        },
        rooms: vec![RoomSpec {
            id: RoomId(0),
            room_type: RoomType::LivingRoom,
            rect: Rect {
                min: [0.0, 0.0],
                max: [6.0, 6.0],
            },
        }],
        doors: vec![],
        structure,
        objects: vec![ObjectSpec {
            instance: InstanceId(100),
            category: "test_box".into(),
            room: RoomId(0),
            center: [3.0, 1.5, 2.0],
            size: [1.0, 1.0, 1.0],
            yaw_rad: 0.0,
            color: color([150, 60, 40]),
            material: Wood,
            support: None,
            state: None,
        }],
    }
}

struct Frame {
    rgb: Vec<u8>,
    depth: Vec<f32>,
    inst: Vec<u32>,
}

fn render(r: &Renderer, pose: &Pose, k: &PinholeIntrinsics) -> Frame {
    let n = k.pixel_count();
    let mut f = Frame {
        rgb: vec![7; 3 * n],
        depth: vec![-1.0; n],
        inst: vec![u32::MAX; n],
    };
    r.render(
        pose,
        k,
        FrameBuffers {
            rgb: &mut f.rgb,
            depth_m: &mut f.depth,
            instance: &mut f.inst,
        },
    )
    .unwrap();
    f
}

/// Both renderers of the one-room scene (ray caster first), each with `cfg`'s other settings.
fn both(cfg: &RenderConfig) -> [Renderer; 2] {
    [RendererKind::Raycast, RendererKind::Raster].map(|renderer| {
        let c = RenderConfig {
            renderer,
            ..cfg.clone()
        };
        Renderer::new(&one_room_scene(), &c)
    })
}

#[test]
fn centre_pixel_sees_the_box_at_its_plane_distance() {
    for r in both(&RenderConfig::default()) {
        centre_pixel(&r);
    }
}

fn centre_pixel(r: &Renderer) {
    // Camera at (3, 1.5, 5) looking along −z at the box's front face (z = 2.5).
    let pose = camera_pose(&Point3::new(3.0, 0.0, 5.0), 0.0, 1.5, 0.0);
    let k = PinholeIntrinsics::from_hfov(64, 48, 90.0).unwrap();
    let f = render(r, &pose, &k);
    let c = 24 * 64 + 32;
    assert_eq!(f.inst[c], 100);
    assert!((f.depth[c] - 2.5).abs() < 1e-4, "depth {}", f.depth[c]);
    // The far wall's inner face (z = 0.05) beside the box: planar depth 4.95.
    let side = 24 * 64 + 20;
    assert_eq!(f.inst[side], 3);
    assert!(
        (f.depth[side] - 4.95).abs() < 1e-3,
        "depth {}",
        f.depth[side]
    );
    // Everything was written; no pixel is a flat copy of its neighbour across the box face.
    assert!(f.inst.iter().all(|&i| i != u32::MAX && i != 0));
    assert!(f.depth.iter().all(|&d| d > 0.0));
    let row: Vec<u8> = (20..30).map(|u| f.rgb[3 * (24 * 64 + u)]).collect();
    assert!(
        row.windows(2).any(|w| w[0] != w[1]),
        "textured, not flat: {row:?}"
    );
}

#[test]
fn rays_out_of_the_house_miss() {
    let cfg = RenderConfig {
        miss_depth_m: -3.0,
        ..RenderConfig::default()
    };
    for r in both(&cfg) {
        // Outside the room at z = 10, looking away from it (+z).
        let pose = camera_pose(&Point3::new(3.0, 0.0, 10.0), std::f32::consts::PI, 1.5, 0.0);
        let k = PinholeIntrinsics::from_hfov(16, 8, 90.0).unwrap();
        let f = render(&r, &pose, &k);
        assert!(f.inst.iter().all(|&i| i == 0));
        assert!(f.depth.iter().all(|&d| d == -3.0));
        assert!(f.rgb.iter().all(|&c| c == 0));
    }
}

/// Looking straight at a wall, planar depth is constant along a row (ray distance is not).
#[test]
fn depth_is_planar() {
    for r in both(&RenderConfig::default()) {
        // From (3, 1.5, 3) looking along +z at the wall whose inner face is z = 5.95.
        let pose = camera_pose(&Point3::new(3.0, 0.0, 3.0), std::f32::consts::PI, 1.5, 0.0);
        let k = PinholeIntrinsics::from_hfov(80, 40, 60.0).unwrap();
        let f = render(&r, &pose, &k);
        for u in 0..80 {
            let i = 20 * 80 + u;
            assert_eq!(f.inst[i], 4);
            assert!((f.depth[i] - 2.95).abs() < 1e-4, "u {u}: {}", f.depth[i]);
        }
    }
}

#[test]
fn rectangular_and_tiny_images() {
    for r in both(&RenderConfig::default()) {
        let pose = camera_pose(&Point3::new(3.0, 0.0, 5.0), 0.0, 1.5, -0.5);
        for (w, h) in [(1, 1), (1, 7), (33, 5), (5, 33)] {
            let k = PinholeIntrinsics::from_hfov(w, h, 120.0).unwrap();
            let f = render(&r, &pose, &k);
            assert!(f.inst.iter().all(|&i| i != u32::MAX));
        }
    }
}

#[test]
fn bad_buffers_and_sizes_are_errors() {
    let r = Renderer::new(&one_room_scene(), &RenderConfig::default());
    let pose = camera_pose(&Point3::new(3.0, 0.0, 5.0), 0.0, 1.5, 0.0);
    let k = PinholeIntrinsics::from_hfov(8, 8, 90.0).unwrap();
    let (mut rgb, mut d, mut i) = (vec![0u8; 3 * 64], vec![0f32; 63], vec![0u32; 64]);
    let e = r.render(
        &pose,
        &k,
        FrameBuffers {
            rgb: &mut rgb,
            depth_m: &mut d,
            instance: &mut i,
        },
    );
    assert!(matches!(
        e,
        Err(RenderError::Buffer(WorldError::BufferSize {
            channel: "depth",
            ..
        }))
    ));
    let zero = PinholeIntrinsics { width: 0, ..k };
    let e = r.render(
        &pose,
        &zero,
        FrameBuffers {
            rgb: &mut [],
            depth_m: &mut [],
            instance: &mut [],
        },
    );
    assert!(matches!(e, Err(RenderError::ZeroSize { .. })));
    let mut bad = pose;
    bad.translation.vector.x = f32::NAN;
    let mut d = vec![0f32; 64];
    let e = r.render(
        &bad,
        &k,
        FrameBuffers {
            rgb: &mut rgb,
            depth_m: &mut d,
            instance: &mut i,
        },
    );
    assert!(matches!(e, Err(RenderError::BadPose(_))));
}

#[test]
fn pngs_are_written_and_errors_name_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("a.png");
    save_rgb_png(&p, &[10; 3 * 6], 3, 2).unwrap();
    let img = image::open(&p).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (3, 2));
    let range = save_depth_png(dir.path().join("d.png"), &[0.0, 1.0, 2.0, 3.0], 2, 2).unwrap();
    assert_eq!(range, (1.0, 3.0));
    let d = image::open(dir.path().join("d.png")).unwrap().to_rgb8();
    assert_eq!(d.get_pixel(0, 0).0, [0, 0, 0], "miss is black");
    assert_ne!(d.get_pixel(1, 0).0, d.get_pixel(1, 1).0);
    save_instance_png(dir.path().join("i.png"), &[0, 1, 2, 2], 2, 2).unwrap();
    let i = image::open(dir.path().join("i.png")).unwrap().to_rgb8();
    assert_eq!(i.get_pixel(0, 0).0, [0, 0, 0]);
    assert_ne!(i.get_pixel(1, 0).0, i.get_pixel(0, 1).0);
    assert_eq!(i.get_pixel(0, 1).0, i.get_pixel(1, 1).0);
    let e = save_rgb_png(&p, &[0; 5], 3, 2).unwrap_err();
    assert!(e.to_string().contains("a.png"), "{e}");
    let missing = dir.path().join("no/such/dir/x.png");
    let e = save_instance_png(&missing, &[1], 1, 1).unwrap_err();
    assert!(e.to_string().contains("no/such/dir/x.png"), "{e}");
    assert!(save_depth_png(&p, &[], 0, 0).is_err());
}

#[test]
fn every_material_is_textured() {
    for m in Material::ALL {
        let vals: Vec<f32> = (0..200)
            .map(|i| {
                let x = i as f32 * 0.0137;
                texture(m, [x, 0.3 + x * 0.5, 1.0], [0.0, 0.0, 1.0])
            })
            .collect();
        let lo = vals.iter().copied().fold(f32::MAX, f32::min);
        let hi = vals.iter().copied().fold(f32::MIN, f32::max);
        assert!(hi - lo > 0.05, "{m:?} is flat: {lo}..{hi}");
        assert!(lo >= -1.0 && hi <= 1.0);
    }
}

/// Distance-like test of `p` against the surface of a part: inside (with tolerance) and
/// within `eps` of its boundary.
fn on_surface(prim: &Primitive, p: [f32; 3], eps: f32) -> bool {
    if !prim.contains(p, eps) {
        return false;
    }
    match *prim {
        Primitive::Box {
            center,
            half_extents,
        } => (0..3).any(|k| (half_extents[k] - (p[k] - center[k]).abs()).abs() < eps),
        Primitive::Cylinder {
            center,
            half_height,
            radius,
        } => {
            let (dx, dz) = (p[0] - center[0], p[2] - center[2]);
            ((dx * dx + dz * dz).sqrt() - radius).abs() < eps
                || (half_height - (p[1] - center[1]).abs()).abs() < eps
        }
    }
}

/// A small furnished room: the one-room scene plus a table, a lamp, a chair and a plant.
fn furnished() -> SceneSpec {
    let mut s = one_room_scene();
    let base = s.objects[0].clone();
    for (i, (cat, center, size, q)) in [
        ("table", [1.5, 0.375, 4.0], [1.2, 0.75, 0.8], 1),
        ("lamp", [5.0, 0.25, 5.0], [0.3, 0.5, 0.3], 0),
        ("chair", [4.0, 0.45, 4.0], [0.5, 0.9, 0.5], 2),
        ("plant", [1.0, 0.4, 1.0], [0.4, 0.8, 0.4], 0),
    ]
    .into_iter()
    .enumerate()
    {
        s.objects.push(ObjectSpec {
            instance: InstanceId(200 + i as u32),
            category: cat.into(),
            center,
            size,
            yaw_rad: q as f32 * std::f32::consts::FRAC_PI_2,
            ..base.clone()
        });
    }
    s
}

proptest! {
    /// The libm-free floor and rounding agree exactly with the standard library.
    #[test]
    fn fast_floor_and_round_match_std(x in -1e9f32..1e9, y in 0f32..300.0, k in 0u32..256) {
        for v in [x, x / 1e4, x / 1e7, k as f32, k as f32 + 0.5, -(k as f32) - 0.5] {
            prop_assert_eq!(floor_i(v), (v.floor(), v.floor() as i32), "{}", v);
        }
        for v in [y, k as f32, k as f32 + 0.5, k as f32 + 0.499_999_97] {
            prop_assert_eq!(round_u8(v), v.round().clamp(0.0, 255.0) as u8, "{}", v);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    /// The depth at a pixel, back-projected with the intrinsics and the camera pose, lands on
    /// the surface of the object the instance channel names (within 5 mm).
    #[test]
    fn back_projected_depth_lands_on_the_hit_surface(
        x in 0.5f32..5.5, z in 0.5f32..5.5, h in 0.3f32..2.3,
        yaw in -3.1f32..3.1, tilt in -0.8f32..0.4, fov in 40f32..130.0,
    ) {
        let scene = furnished();
        let parts = scene_parts(&scene);
        let r = Renderer::from_world(RayWorld::from_parts(&parts), &RenderConfig::default());
        let pose = camera_pose(&Point3::new(x, 0.0, z), yaw, h, tilt);
        let k = PinholeIntrinsics::from_hfov(40, 30, fov).unwrap();
        let f = render(&r, &pose, &k);
        for v in (0..30).step_by(3) {
            for u in (0..40).step_by(3) {
                let i = (v * 40 + u) as usize;
                let id = f.inst[i];
                if id == 0 {
                    continue;
                }
                let pc = k.unproject(u, v, f.depth[i]);
                let pw = pose * Point3::from(pc);
                let p = [pw.x, pw.y, pw.z];
                let on = parts
                    .iter()
                    .filter(|q| q.instance.0 == id)
                    .any(|q| on_surface(&q.primitive, p, 5e-3));
                prop_assert!(on, "pixel ({u},{v}) id {id} depth {} -> {p:?} not on its surface", f.depth[i]);
            }
        }
    }
}
