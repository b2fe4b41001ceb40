//! Cross-renderer check: one generated house, exported as an HM3D scene folder
//! (`scope_sim::hm3d_export`), rendered from the same 20 agent poses through the bridge on the
//! stand-in `habitat_sim` (trimesh + Embree ray casting, habitat's sensor conventions) and
//! through scope-sim's own renderer (`SimWorld`, parry3d). Depth must agree within 2 cm on
//! ≥ 98 % of the pixels both renderers see something in, and instance ids must be equal on
//! ≥ 97 % of all pixels. Both renders are asked for the way each side is used: the bridge gets
//! the agent's floor point and yaw and applies the camera height, −30° tilt and hfov itself
//! (habitat's `CameraSensorSpec.position` / `orientation` / `hfov`), SimWorld gets the same
//! agent state and applies scope-core's `camera_pose`; so a disagreement in the frame, the
//! quaternion order, the sign of the tilt, the hfov or the row order shows up here.
//! The interpreter comes from `SCOPE_BRIDGE_PYTHON`.

#![allow(clippy::unwrap_used)] // a test fails loudly on a broken setup

mod common;

use common::TestEnv;
use scope_core::camera::PinholeIntrinsics;
use scope_core::config::ScopeConfig;
use scope_core::frame::{AgentState, Point3};
use scope_habitat::BridgeProcess;
use scope_habitat::protocol::Kind;
use scope_sim::hm3d_export::export_hm3d;
use scope_sim::scene::generate::generate;
use scope_sim::sim_world::{Frame, SimWorld};
use std::time::Duration;

/// Image side (pixels): small enough for seconds, large enough for percentages to mean
/// something (25 600 pixels a view).
const SIDE: u32 = 160;
const POSES: usize = 20;
const DEPTH_TOL_M: f32 = 0.02;

#[derive(serde::Deserialize)]
struct Rendered {
    seq: u64,
    request_id: u64,
}

/// 20 navigable agent poses spread over the house: cells taken at even strides through the
/// navigable cells (row-major, so from one end of the house to the other), each with its own
/// heading (golden-angle steps, so every direction is covered).
fn poses(world: &SimWorld) -> Vec<AgentState> {
    let nav = world.nav();
    let cells: Vec<(usize, usize)> = (0..nav.height())
        .flat_map(|j| (0..nav.width()).map(move |i| (i, j)))
        .filter(|&(i, j)| nav.navigable_mask()[j * nav.width() + i])
        .collect();
    assert!(cells.len() > 1000, "the house has navigable floor");
    (0..POSES)
        .map(|k| {
            let (i, j) = cells[(2 * k + 1) * cells.len() / (2 * POSES)];
            let p = nav.cell_center(i, j);
            AgentState {
                position: Point3::new(p.x, nav.floor_y(), p.z),
                yaw_rad: (k as f32 * 2.399_963).rem_euclid(std::f32::consts::TAU)
                    - std::f32::consts::PI,
            }
        })
        .collect()
}

#[test]
fn the_stand_in_and_scope_sim_render_the_same_house() {
    let mut cfg = ScopeConfig::default();
    cfg.agent.image_width = SIDE;
    cfg.agent.image_height = SIDE;
    assert_eq!(cfg.agent.camera_tilt_deg, -30.0, "the reference's camera");
    let scene = generate(11, &cfg.scene, &cfg.agent).unwrap();
    let world = SimWorld::new(scene, &cfg).unwrap();
    let env = TestEnv::new("cross_renderer");
    let paths = export_hm3d(world.scene(), world.nav(), &env.dir.path().join("hm3d")).unwrap();

    let mut bridge = BridgeProcess::start(&env.spawn(0)).unwrap();
    let a = &cfg.agent;
    let c = bridge.client();
    let loaded: serde_json::Value = c
        .request(
            Kind::LoadScene,
            &serde_json::json!({
                "scene": paths.mesh,
                "semantic": "on",
                "sensor": {"width": SIDE, "height": SIDE, "hfov_deg": a.hfov_deg,
                           "sensor_height_m": a.camera_height_m,
                           "tilt_rad": a.camera_tilt_deg.to_radians()},
                "agent": {"radius_m": a.radius_m, "height_m": a.camera_height_m},
            }),
        )
        .unwrap();
    assert_eq!(loaded["semantic"], true, "{loaded}");
    let k = PinholeIntrinsics::from_hfov(SIDE, SIDE, a.hfov_deg).unwrap();
    let n = (SIDE * SIDE) as usize;

    let (mut depth_ok, mut both_valid, mut ids_equal, mut one_valid) = (0usize, 0, 0, 0);
    let mut worst = (1.0f64, 1.0f64);
    for (i, agent) in poses(&world).iter().enumerate() {
        let ours = world.render_view(agent, 0.0, &k).unwrap();
        let p = agent.position;
        let r: Rendered = c
            .request(
                Kind::Render,
                &serde_json::json!({"position": [p.x, p.y, p.z], "yaw_rad": agent.yaw_rad}),
            )
            .unwrap();
        let mut theirs = Frame::zeroed(k);
        c.receive_frame(
            r.request_id,
            r.seq,
            SIDE,
            SIDE,
            theirs.buffers(),
            Duration::from_secs(30),
        )
        .unwrap();
        let (mut d_ok, mut valid, mut id_eq, mut lone) = (0usize, 0usize, 0usize, 0usize);
        for px in 0..n {
            let (da, db) = (ours.depth_m[px], theirs.depth_m[px]);
            // scope-sim marks a miss with instance 0 (its depth is the configured miss
            // value); habitat with depth 0.
            match (ours.instance[px] != 0, db > 0.0) {
                (true, true) => {
                    valid += 1;
                    d_ok += usize::from((da - db).abs() <= DEPTH_TOL_M);
                }
                (false, false) => {}
                _ => lone += 1,
            }
            id_eq += usize::from(ours.instance[px] == theirs.instance[px]);
        }
        let (fd, fi) = (d_ok as f64 / valid.max(1) as f64, id_eq as f64 / n as f64);
        println!(
            "pose {i:2}: agent ({:6.2}, {:6.2}) yaw {:6.1}°: depth within 2 cm {:6.2} % of {valid} \
             pixels seen by both ({lone} seen by one only), ids equal {:6.2} %",
            p.x,
            p.z,
            agent.yaw_rad.to_degrees(),
            100.0 * fd,
            100.0 * fi
        );
        worst = (worst.0.min(fd), worst.1.min(fi));
        depth_ok += d_ok;
        both_valid += valid;
        ids_equal += id_eq;
        one_valid += lone;
    }
    let total = POSES * n;
    let fd = depth_ok as f64 / both_valid as f64;
    let fi = ids_equal as f64 / total as f64;
    println!(
        "all {POSES} poses, {SIDE}x{SIDE}, hfov {}°, tilt {}°: depth within 2 cm on {:.2} % of \
         {both_valid} pixels seen by both ({one_valid} seen by one only), ids equal on {:.2} % \
         of {total}; worst pose {:.2} % / {:.2} %",
        a.hfov_deg,
        a.camera_tilt_deg,
        100.0 * fd,
        100.0 * fi,
        100.0 * worst.0,
        100.0 * worst.1
    );
    assert!(
        both_valid as f64 >= 0.98 * total as f64,
        "both renderers see a surface on only {both_valid} of {total} pixels"
    );
    assert!(
        fd >= 0.98,
        "depth within 2 cm on {:.2} % of pixels",
        100.0 * fd
    );
    assert!(
        fi >= 0.97,
        "instance ids equal on {:.2} % of pixels",
        100.0 * fi
    );
    assert!(bridge.stop().unwrap().success());
    assert_eq!(env.wait_clean(), Vec::<std::path::PathBuf>::new());
}
