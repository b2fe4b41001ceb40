//! The real Python bridge (`python -m scope_habitat serve`) on the stand-in `habitat_sim`,
//! driven over iceoryx2. The interpreter comes from `SCOPE_BRIDGE_PYTHON` (`bash .ci/run` sets
//! it); every test has its own service prefix, iceoryx2 root and file prefix.

mod common;

use common::TestEnv;
use scope_habitat::protocol::{HABITAT_SIM_VERSION, ICEORYX2_VERSION, Kind, PROTOCOL_VERSION};
use scope_habitat::{BridgeError, BridgeProcess};
use std::time::Duration;

#[test]
fn hello_reports_the_versions() {
    let env = TestEnv::new("hello");
    let mut bridge = BridgeProcess::start(&env.spawn(0)).unwrap();
    let hello = bridge.hello().clone();
    assert_eq!(hello.protocol, PROTOCOL_VERSION);
    assert_eq!(hello.iceoryx2, ICEORYX2_VERSION);
    assert_eq!(hello.habitat_sim, HABITAT_SIM_VERSION);
    assert!(hello.standin, "the tests run the stand-in");
    assert_eq!(hello.pid, bridge.pid());
    assert!(!hello.scene_loaded);
    assert!(
        !env.leftovers().is_empty(),
        "a live bridge has files under the test's iceoryx2 root and prefix"
    );
    // A query before any scene is a typed error with the server's message.
    let err = bridge
        .client()
        .request::<serde_json::Value>(Kind::Bounds, &serde_json::json!({}))
        .unwrap_err();
    assert!(
        matches!(
            err,
            BridgeError::NoScene {
                kind: Kind::Bounds,
                ..
            }
        ),
        "{err}"
    );
    let status = bridge.stop().unwrap();
    assert!(status.success(), "{status}");
    assert_eq!(env.wait_clean(), Vec::<std::path::PathBuf>::new());
}

#[derive(serde::Deserialize)]
struct Rendered {
    seq: u64,
    request_id: u64,
}

#[test]
fn a_held_frame_is_read_in_place_and_outlives_the_next_render() {
    let env = TestEnv::new("held");
    let mut bridge = BridgeProcess::start(&env.spawn(0)).unwrap();
    let scene = env.scene();
    let c = bridge.client();
    let _: serde_json::Value = c
        .request(
            Kind::LoadScene,
            &serde_json::json!({"scene": scene, "semantic": "on", "sensor": {"tilt_rad": 0.0}}),
        )
        .unwrap();
    let render = |c: &mut scope_habitat::BridgeClient, x: f64, yaw: f64| {
        let r: Rendered = c
            .request(
                Kind::Render,
                &serde_json::json!({"position": [x, 0.0, 3.0], "yaw_rad": yaw}),
            )
            .unwrap();
        c.take_frame(r.request_id, r.seq, 33, 25, Duration::from_secs(5))
            .unwrap()
    };
    let first = render(c, 2.5, std::f64::consts::FRAC_PI_2);
    let centre = 12 * 33 + 16;
    assert!((first.depth_m()[centre] - 2.5).abs() < 1e-5);
    assert_eq!(first.instance()[centre], 3, "the west wall");
    assert_eq!(first.rgba()[4 * centre..4 * centre + 4], [180, 30, 30, 255]);
    assert!(first.has_semantic());
    let kept = first.depth_m().to_vec();
    let second = render(c, 5.0, -std::f64::consts::FRAC_PI_2);
    assert_eq!(second.header().seq, first.header().seq + 1);
    assert_ne!(second.depth_m(), &kept[..]);
    assert_eq!(
        first.depth_m(),
        &kept[..],
        "a held frame is not overwritten"
    );
    drop((first, second));
    assert!(bridge.stop().unwrap().success());
    assert_eq!(env.wait_clean(), Vec::<std::path::PathBuf>::new());
}
