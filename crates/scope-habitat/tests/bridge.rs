//! The real Python bridge (`python -m scope_habitat serve`) on the stand-in `habitat_sim`,
//! driven over iceoryx2. The interpreter comes from `SCOPE_BRIDGE_PYTHON` (`bash .ci/test` sets
//! it); every test has its own service prefix, iceoryx2 root and file prefix.

mod common;

use common::TestEnv;
use scope_habitat::protocol::{HABITAT_SIM_VERSION, ICEORYX2_VERSION, Kind, PROTOCOL_VERSION};
use scope_habitat::{BridgeError, BridgeProcess};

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
