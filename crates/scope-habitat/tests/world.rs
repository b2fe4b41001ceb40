//! `HabitatWorld` over the real Python bridge on the stand-in `habitat_sim` (the test room of
//! `bridge/tests/scenes.py`): renders, geodesics, paths, objects, and the failure modes (hung,
//! killed, missing habitat_sim). The interpreter comes from `SCOPE_BRIDGE_PYTHON`.

#![allow(clippy::unwrap_used)] // a test fails loudly on a broken setup

mod common;

use common::TestEnv;
use scope_core::camera::PinholeIntrinsics;
use scope_core::config::ScopeConfig;
use scope_core::frame::{Point3, camera_pose};
use scope_core::ids::InstanceId;
use scope_core::world::{FrameBuffers, World, WorldError};
use scope_habitat::protocol::Kind;
use scope_habitat::{
    BridgeError, BridgeProcess, Connection, HabitatWorld, SceneSpec, SemanticMode,
};
use std::f32::consts::FRAC_PI_2;
use std::path::PathBuf;
use std::time::{Duration, Instant};

const W: u32 = 33;
const H: u32 = 25;
/// Semantic ids and colours of `bridge/tests/scenes.py`.
const WEST: u32 = 3;
const CHAIR: u32 = 7;
const WEST_RGB: [u8; 3] = [180, 30, 30];

fn a() -> Point3 {
    Point3::new(1.0, 0.0, 3.0) // open floor, west half
}
fn b() -> Point3 {
    Point3::new(1.0, 0.0, 1.8) // 1.2 m from A in a straight line
}
fn c() -> Point3 {
    Point3::new(4.5, 0.0, 1.0) // east of the partition
}
fn d() -> Point3 {
    Point3::new(5.5, 0.0, 0.5) // inside the closed closet: an island
}

fn cfg() -> ScopeConfig {
    let mut cfg = ScopeConfig::default();
    cfg.agent.image_width = W;
    cfg.agent.image_height = H;
    cfg.agent.hfov_deg = 90.0;
    cfg.agent.camera_tilt_deg = 0.0;
    cfg.agent.camera_height_m = 1.5;
    cfg.agent.radius_m = 0.1;
    cfg
}

fn world(env: &TestEnv, k: u32) -> HabitatWorld {
    let process = BridgeProcess::start(&env.spawn(k)).unwrap();
    let mut spec = SceneSpec::new(env.scene());
    spec.semantic = SemanticMode::On;
    spec.seed = 7;
    HabitatWorld::load(Connection::Owned(Box::new(process)), &cfg(), &spec).unwrap()
}

fn pid_of(w: &HabitatWorld) -> u32 {
    match &mut *w.connection().unwrap() {
        Connection::Owned(p) => p.pid(),
        Connection::External(_) => unreachable!(),
    }
}

/// `HabitatWorld` can be shared between the episode's actors.
const _: fn() = || {
    fn shared<T: World + Send + Sync + 'static>() {}
    shared::<HabitatWorld>();
};

#[test]
fn renders_a_known_depth_instance_and_colour_at_the_centre() {
    let env = TestEnv::new("render");
    let w = world(&env, 0);
    assert_eq!(w.scene_id().0, "TEST");
    assert!(w.has_semantics());
    assert!(w.navigable_area_m2() > 10.0);
    let k = *w.intrinsics();
    assert_eq!((k.width, k.height), (W, H));
    assert!((k.fx - 16.5).abs() < 1e-4 && (k.cx - 16.5).abs() < 1e-6);
    let intr = PinholeIntrinsics::from_hfov(W, H, 90.0).unwrap();
    let n = (W * H) as usize;
    let (mut rgb, mut depth, mut inst) = (vec![0u8; 3 * n], vec![0f32; n], vec![0u32; n]);
    // Looking west (yaw +90°) from (2.5, 0, 3): the west wall 2.5 m ahead.
    let pose = camera_pose(&Point3::new(2.5, 0.0, 3.0), FRAC_PI_2, 1.5, 0.0);
    w.render(
        &pose,
        &intr,
        FrameBuffers {
            rgb: &mut rgb,
            depth_m: &mut depth,
            instance: &mut inst,
        },
    )
    .unwrap();
    let centre = 12 * W as usize + 16;
    assert!(
        (depth[centre] - 2.5).abs() < 1e-4,
        "depth {}",
        depth[centre]
    );
    assert_eq!(inst[centre], WEST);
    assert_eq!(rgb[3 * centre..3 * centre + 3], WEST_RGB);
    assert_eq!(inst[16], 2, "row 0 is the top row: the ceiling");
    assert_eq!(
        inst[24 * W as usize + 16],
        1,
        "the bottom row sees the floor"
    );
    // Buffers of the wrong size are refused before any request.
    let mut small = vec![0f32; n - 1];
    let err = w
        .render(
            &pose,
            &intr,
            FrameBuffers {
                rgb: &mut rgb,
                depth_m: &mut small,
                instance: &mut inst,
            },
        )
        .unwrap_err();
    assert!(matches!(
        err,
        WorldError::BufferSize {
            channel: "depth",
            ..
        }
    ));
    // The same view lent out in place: the bridge's RGBA sample itself, equal to the copy.
    let held = w.render_held(&pose, &intr).unwrap().unwrap();
    let v = held.view();
    assert_eq!((v.width, v.height, v.rgb_channels), (W, H, 4));
    let as_rgb: Vec<u8> = v
        .rgb
        .chunks_exact(4)
        .flat_map(|p| [p[0], p[1], p[2]])
        .collect();
    assert_eq!(as_rgb, rgb);
    assert_eq!(v.instance, &inst[..]);
    let bits = |d: &[f32]| d.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(v.depth_m), bits(&depth));
    // A narrower view is cut from it into a frame of its own (RGB), centred on the same wall.
    let narrow = PinholeIntrinsics::from_hfov(11, 11, 45.0).unwrap();
    let cut = w.render_held(&pose, &narrow).unwrap().unwrap();
    let c = cut.view();
    assert_eq!((c.width, c.height, c.rgb_channels), (11, 11, 3));
    assert_eq!(c.instance[5 * 11 + 5], WEST);
    assert_eq!(c.rgb[3 * (5 * 11 + 5)..3 * (5 * 11 + 5) + 3], WEST_RGB);
    drop((held, cut));
    // The bridge lets this client hold `frames.borrowed` (4) samples: three are lent, the
    // fourth slot stays free for the next render, whose frame is then copied, not refused.
    let lent: Vec<_> = (0..3)
        .map(|_| w.render_held(&pose, &intr).unwrap().unwrap())
        .collect();
    assert!(
        lent.iter().all(|f| f.view().rgb_channels == 4),
        "lent in place"
    );
    let copied = w.render_held(&pose, &intr).unwrap().unwrap();
    assert_eq!(
        copied.view().rgb_channels,
        3,
        "over the budget: a copy of its own"
    );
    assert_eq!(copied.view().instance, &inst[..]);
    drop((lent, copied));
    let again = w.render_held(&pose, &intr).unwrap().unwrap();
    assert_eq!(
        again.view().rgb_channels,
        4,
        "lent again once the others are back"
    );
    drop(again);
    drop(w);
    assert_eq!(env.wait_clean(), Vec::<PathBuf>::new());
}

#[test]
fn geodesic_to_many_is_the_minimum_and_paths_walk_the_navmesh() {
    let env = TestEnv::new("geodesic");
    let w = world(&env, 0);
    let many = w.geodesic_distance(&a(), &[c(), b(), d()]).unwrap();
    let to_b = w.geodesic_distance(&a(), &[b()]).unwrap();
    let to_c = w.geodesic_distance(&a(), &[c()]).unwrap();
    assert!((to_b - 1.2).abs() < 1e-4, "{to_b}");
    assert!(to_c > to_b);
    assert_eq!(many, to_b.min(to_c));
    let path = w.shortest_path(&a(), &c()).unwrap();
    assert!((path[0] - a()).norm() < 1e-4 && (path[path.len() - 1] - c()).norm() < 1e-4);
    let length: f32 = path.windows(2).map(|p| (p[1] - p[0]).norm()).sum();
    assert!((length - to_c).abs() < 1e-3, "{length} vs {to_c}");
    let hop = w.move_towards(&a(), &c(), 1.0).unwrap();
    assert!(!hop.arrived && (hop.travelled_m - 1.0).abs() < 1e-4);
    assert!(w.is_navigable(&hop.position));
    let all = w.move_towards(&a(), &b(), 5.0).unwrap();
    assert!(all.arrived && (all.position - b()).norm() < 1e-4);
    assert!(w.is_navigable(&a()));
    assert!(
        !w.is_navigable(&Point3::new(3.05, 0.0, 1.0)),
        "the partition"
    );
    let snapped = w.snap_point(&Point3::new(1.0, 0.4, 1.0)).unwrap();
    assert!((snapped - Point3::new(1.0, 0.0, 1.0)).norm() < 1e-4);
    assert!(matches!(
        w.snap_point(&Point3::new(30.0, 0.0, 30.0)),
        Err(WorldError::OffMap { .. })
    ));
    let chair = w.object(InstanceId(CHAIR)).unwrap();
    assert_eq!(chair.category, "chair");
    assert!((chair.center - Point3::new(2.3, 0.45, 0.8)).norm() < 1e-4);
    assert!(w.objects().iter().all(|o| o.category != "wall"));
    assert!(matches!(
        w.object(InstanceId(999)),
        Err(WorldError::UnknownInstance(_))
    ));
    let (lo, hi) = w.bounds();
    assert!(lo.x >= 0.0 && hi.x <= 6.0);
}

#[test]
fn an_unreachable_target_is_unreachable() {
    let env = TestEnv::new("unreachable");
    let w = world(&env, 0);
    assert_eq!(
        w.geodesic_distance(&a(), &[d()]),
        Err(WorldError::Unreachable)
    );
    assert_eq!(w.shortest_path(&a(), &d()), Err(WorldError::Unreachable));
    assert!(matches!(
        w.move_towards(&a(), &d(), 1.0),
        Err(WorldError::Unreachable)
    ));
    assert_eq!(w.geodesic_distance(&a(), &[]), Err(WorldError::Unreachable));
}

#[test]
fn a_hung_bridge_times_out_within_the_timeout() {
    let env = TestEnv::new("hung");
    let mut spawn = env.spawn(0);
    spawn.options.request_timeout = Duration::from_secs(2);
    let mut process = BridgeProcess::start(&spawn).unwrap();
    let pid = process.pid();
    common::signal(pid, libc::SIGSTOP);
    let t0 = Instant::now();
    let err = process
        .client()
        .request::<serde_json::Value>(Kind::Hello, &serde_json::json!({}))
        .unwrap_err();
    let waited = t0.elapsed();
    assert!(
        matches!(err, BridgeError::Timeout { kind: Kind::Hello, seconds } if seconds == 2.0),
        "{err}"
    );
    assert!(
        err.to_string().contains("hello timed out after 2.0 s"),
        "{err}"
    );
    assert!(
        waited >= Duration::from_secs(2) && waited < Duration::from_secs(6),
        "{waited:?}"
    );
    common::signal(pid, libc::SIGCONT);
    // Through the world too: a WorldError::Bridge naming the request and the timeout.
    let mut spec = SceneSpec::new(env.scene());
    spec.semantic = SemanticMode::On;
    let w = HabitatWorld::load(Connection::Owned(Box::new(process)), &cfg(), &spec).unwrap();
    common::signal(pid, libc::SIGSTOP);
    let t0 = Instant::now();
    let err = w.geodesic_distance(&a(), &[b()]).unwrap_err();
    assert!(t0.elapsed() < Duration::from_secs(6));
    let WorldError::Bridge { message } = err else {
        panic!("{err:?}")
    };
    assert!(
        message.contains("geodesic_distance timed out after 2.0 s"),
        "{message}"
    );
    common::signal(pid, libc::SIGCONT);
    drop(w);
    assert_eq!(env.wait_clean(), Vec::<PathBuf>::new());
}

#[test]
fn a_killed_bridge_fails_the_next_call_and_a_new_one_serves_the_prefix() {
    let env = TestEnv::new("killed");
    let w = world(&env, 0);
    let pid = pid_of(&w);
    common::signal(pid, libc::SIGKILL);
    let t0 = Instant::now();
    let err = w.geodesic_distance(&a(), &[b()]).unwrap_err();
    assert!(
        t0.elapsed() < Duration::from_secs(5),
        "noticed without the full timeout"
    );
    let WorldError::Bridge { message } = err else {
        panic!("{err:?}")
    };
    assert!(
        message.contains("the bridge is gone") && message.contains("exited"),
        "{message}"
    );
    assert!(!w.is_navigable(&a()), "a dead bridge answers false");
    drop(w);
    // A new bridge on the same service prefix (and iceoryx2 prefix) works, and nothing of the
    // killed one is left afterwards.
    let w = world(&env, 0);
    assert!((w.geodesic_distance(&a(), &[b()]).unwrap() - 1.2).abs() < 1e-4);
    drop(w);
    assert_eq!(env.wait_clean(), Vec::<PathBuf>::new());
}

#[test]
fn a_missing_habitat_sim_is_a_start_error_naming_the_interpreter() {
    let env = TestEnv::new("nohabitat");
    let mut spawn = env.spawn(0);
    spawn.env = vec![("PYTHONPATH".to_owned(), String::new())];
    spawn.options.connect_timeout = Duration::from_secs(20);
    let t0 = Instant::now();
    let err = BridgeProcess::start(&spawn).unwrap_err();
    assert!(
        t0.elapsed() < Duration::from_secs(15),
        "the exit is noticed at once"
    );
    assert!(
        matches!(&err, BridgeError::HabitatSimMissing { python, .. } if *python == spawn.python),
        "{err}"
    );
    let text = err.to_string();
    assert!(
        text.contains(&spawn.python) && text.contains("habitat_sim"),
        "{text}"
    );
    let mut bad = env.spawn(1);
    bad.python = "/nonexistent/python3".to_owned();
    assert!(matches!(
        BridgeProcess::start(&bad),
        Err(BridgeError::Spawn { .. })
    ));
}
