//! The `hello` handshake: what a bridge reports ([`HelloInfo`]) and the version check ([`check_versions`]).

use super::*;

/// What the bridge reported in its `hello` reply.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
pub struct HelloInfo {
    /// Its protocol version.
    pub protocol: u32,
    /// Its iceoryx2 version.
    pub iceoryx2: String,
    /// Its habitat-sim version.
    pub habitat_sim: String,
    /// Whether it runs the tests' stand-in `habitat_sim`.
    #[serde(default)]
    pub standin: bool,
    /// Its Python version.
    #[serde(default)]
    pub python: String,
    /// Its interpreter (`sys.executable`).
    #[serde(default)]
    pub executable: String,
    /// Its process id.
    pub pid: u32,
    /// Header type names and sizes: `request_header`, `response_header`, `frame_header`.
    #[serde(default)]
    pub types: std::collections::BTreeMap<String, (String, usize)>,
    /// Whether a scene is loaded.
    #[serde(default)]
    pub scene_loaded: bool,
}

/// Refuses a `hello` of another protocol, iceoryx2 or habitat-sim version, or of other header
/// types (name or size).
///
/// # Errors
/// [`BridgeError::Version`] naming what differs.
pub fn check_versions(info: &HelloInfo) -> Result<(), BridgeError> {
    let mismatch = |what: &str, expected: String, found: String| BridgeError::Version {
        what: what.to_owned(),
        expected,
        found,
    };
    if info.protocol != PROTOCOL_VERSION {
        return Err(mismatch(
            "protocol",
            PROTOCOL_VERSION.to_string(),
            info.protocol.to_string(),
        ));
    }
    if info.iceoryx2 != ICEORYX2_VERSION {
        return Err(mismatch(
            "iceoryx2",
            ICEORYX2_VERSION.to_owned(),
            info.iceoryx2.clone(),
        ));
    }
    if info.habitat_sim != HABITAT_SIM_VERSION {
        return Err(mismatch(
            "habitat_sim",
            HABITAT_SIM_VERSION.to_owned(),
            info.habitat_sim.clone(),
        ));
    }
    let expected = [
        (
            "request_header",
            "ScopeHabitatRequestHeader",
            size_of::<HabitatRequestHeader>(),
        ),
        (
            "response_header",
            "ScopeHabitatResponseHeader",
            size_of::<HabitatResponseHeader>(),
        ),
        (
            "frame_header",
            "ScopeHabitatFrameHeader",
            size_of::<HabitatFrameHeader>(),
        ),
    ];
    for (key, name, size) in expected {
        if let Some((got_name, got_size)) = info.types.get(key)
            && (got_name != name || *got_size != size)
        {
            return Err(mismatch(
                key,
                format!("{name} ({size} bytes)"),
                format!("{got_name} ({got_size} bytes)"),
            ));
        }
    }
    Ok(())
}
