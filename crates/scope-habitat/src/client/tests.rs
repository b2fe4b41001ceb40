//! Unit tests of the bridge client.

use super::*;

#[test]
fn statuses_become_typed_errors_with_the_message() {
    let body = serde_json::json!({"error": "no path", "per_point": [null]});
    let e = status_error(Kind::FindPath, 6, &body);
    assert!(
        matches!(e, BridgeError::Unreachable { kind: Kind::FindPath, ref message } if message == "no path")
    );
    let body = serde_json::json!({"error": "missing files", "missing": ["/x.glb"]});
    let e = status_error(Kind::LoadScene, 5, &body);
    assert!(
        matches!(e, BridgeError::SceneLoadFailed { ref missing, .. } if missing == &["/x.glb"])
    );
    assert!(matches!(
        status_error(Kind::Hello, 77, &body),
        BridgeError::Internal { code: 77, .. }
    ));
}

#[test]
fn a_version_mismatch_is_refused() {
    let good = HelloInfo {
        protocol: PROTOCOL_VERSION,
        iceoryx2: ICEORYX2_VERSION.to_owned(),
        habitat_sim: HABITAT_SIM_VERSION.to_owned(),
        ..HelloInfo::default()
    };
    assert!(check_versions(&good).is_ok());
    let mut bad = good.clone();
    bad.protocol = PROTOCOL_VERSION - 1;
    assert!(
        matches!(check_versions(&bad), Err(BridgeError::Version { ref what, .. }) if what == "protocol")
    );
    let mut bad = good.clone();
    bad.iceoryx2 = "0.9.0".to_owned();
    let e = check_versions(&bad).unwrap_err();
    assert!(e.to_string().contains("iceoryx2 is \"0.9.0\""), "{e}");
    let mut bad = good.clone();
    bad.habitat_sim = "0.3.0".to_owned();
    assert!(check_versions(&bad).is_err());
    let mut bad = good;
    bad.types.insert(
        "frame_header".to_owned(),
        ("ScopeHabitatFrameHeader".to_owned(), 152),
    );
    assert!(
        matches!(check_versions(&bad), Err(BridgeError::Version { ref what, .. }) if what == "frame_header")
    );
}

#[test]
fn this_process_is_alive_and_a_free_pid_is_not() {
    assert!(process_alive(std::process::id()));
    assert!(!process_alive(u32::MAX));
}
