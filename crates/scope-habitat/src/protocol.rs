//! The wire contract of `docs/bridge.md`: service names, the three `#[repr(C)]` user headers,
//! request kinds, status codes and the versions both sides must agree on.

use iceoryx2::prelude::ZeroCopySend;
use std::fmt;

/// The protocol version this crate speaks (the headers' `protocol` field).
pub const PROTOCOL_VERSION: u32 = 2;

/// The iceoryx2 version the bridge must run: iceoryx2's shared memory checks the exact version.
pub const ICEORYX2_VERSION: &str = "0.10.0";

/// The habitat-sim version the bridge is written against (the tests' stand-in reports it too).
pub const HABITAT_SIM_VERSION: &str = "0.2.5";

/// Alignment (bytes) of every payload on the bridge's services.
pub const PAYLOAD_ALIGNMENT: usize = 8;

/// Bytes per pixel of a frame sample: depth `f32`, semantic `u32`, colour RGBA `4 × u8` (as
/// habitat-sim's colour sensor renders it, so the bridge's copy is one contiguous `np.copyto`).
pub const FRAME_BYTES_PER_PIXEL: usize = 12;

/// Bytes per pixel of a frame's colour plane (RGBA).
pub const COLOR_CHANNELS: usize = 4;

/// Frame flag bit: the depth plane holds sensor data.
pub const FLAG_DEPTH: u32 = 1;
/// Frame flag bit: the semantic plane holds sensor data (clear: an all-zero plane).
pub const FLAG_SEMANTIC: u32 = 2;
/// Frame flag bit: the colour (RGBA) plane holds sensor data.
pub const FLAG_RGB: u32 = 4;

/// The request-response control service of prefix `p`.
pub fn ctl_service(p: &str) -> String {
    format!("{p}/ctl")
}

/// The publish-subscribe frame service of prefix `p`.
pub fn frames_service(p: &str) -> String {
    format!("{p}/frames")
}

/// The event service clients notify after sending a request.
pub fn wake_service(p: &str) -> String {
    format!("{p}/ctl/wake")
}

/// The event service the server notifies after every response.
pub fn done_service(p: &str) -> String {
    format!("{p}/ctl/done")
}

/// User header of a request on `P/ctl` (16 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("ScopeHabitatRequestHeader")]
pub struct HabitatRequestHeader {
    /// The client's protocol version ([`PROTOCOL_VERSION`]).
    pub protocol: u32,
    /// The request kind ([`Kind`] as `u32`).
    pub kind: u32,
    /// Chosen by the client, echoed in the response.
    pub request_id: u64,
}

/// User header of a response on `P/ctl` (24 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("ScopeHabitatResponseHeader")]
pub struct HabitatResponseHeader {
    /// The server's protocol version.
    pub protocol: u32,
    /// The request's kind, echoed.
    pub kind: u32,
    /// The request's id, echoed.
    pub request_id: u64,
    /// 0 OK, else a [`Status`] error code.
    pub status: u32,
    /// Number of simulators the server has created (0: no scene yet).
    pub scene_epoch: u32,
}

/// User header of a frame sample on `P/frames` (160 bytes). Positions are habitat-frame
/// metres (y up), rotations unit quaternions `[x, y, z, w]`, intrinsics in pixels.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("ScopeHabitatFrameHeader")]
pub struct HabitatFrameHeader {
    /// Id of the render request.
    pub request_id: u64,
    /// Frame number on `P/frames`, from 1; the render reply names it.
    pub seq: u64,
    /// [`PROTOCOL_VERSION`].
    pub protocol: u32,
    /// Width (pixels).
    pub width: u32,
    /// Height (pixels).
    pub height: u32,
    /// [`FLAG_DEPTH`] | [`FLAG_SEMANTIC`] | [`FLAG_RGB`]: which planes hold sensor data.
    pub flags: u32,
    /// Byte offset of the depth plane (`f32` metres, planar) in the payload.
    pub depth_offset: u64,
    /// Its length (bytes, `4·n`).
    pub depth_len: u64,
    /// Byte offset of the semantic plane (`u32` instance ids).
    pub semantic_offset: u64,
    /// Its length (bytes, `4·n`).
    pub semantic_len: u64,
    /// Byte offset of the colour plane (RGBA, `4 × u8` per pixel; the field keeps the name
    /// `rgb` of protocol 1).
    pub rgb_offset: u64,
    /// Its length (bytes, `4·n`).
    pub rgb_len: u64,
    /// Agent base (floor point), habitat frame, metres.
    pub agent_position: [f32; 3],
    /// Agent rotation `[x, y, z, w]`.
    pub agent_rotation_xyzw: [f32; 4],
    /// Depth camera position, habitat frame, metres.
    pub camera_position: [f32; 3],
    /// Depth camera rotation `[x, y, z, w]` (world_from_camera).
    pub camera_rotation_xyzw: [f32; 4],
    /// Focal length x (pixels).
    pub fx: f32,
    /// Focal length y (pixels).
    pub fy: f32,
    /// Principal point x (pixels).
    pub cx: f32,
    /// Principal point y (pixels).
    pub cy: f32,
    /// Horizontal field of view (radians).
    pub hfov_rad: f32,
    /// As in the response header.
    pub scene_epoch: u32,
}

/// The request kinds (`HabitatRequestHeader::kind`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Kind {
    /// Versions and service names.
    Hello = 1,
    /// Loads (or reuses) a scene.
    LoadScene = 2,
    /// Renders a pose; the frame goes to `P/frames`.
    Render = 3,
    /// Minimum geodesic from a start to many ends.
    GeodesicDistance = 4,
    /// Shortest path between two points.
    FindPath = 5,
    /// Navigability of a point or points.
    IsNavigable = 6,
    /// The navmesh point nearest a point.
    SnapPoint = 7,
    /// A random navigable point.
    RandomNavigablePoint = 8,
    /// The navmesh bounds and area.
    Bounds = 9,
    /// The semantic scene's objects.
    SemanticObjects = 10,
    /// Asks the server to exit 0.
    Shutdown = 11,
}

impl Kind {
    /// The name used in `docs/bridge.md` (`load_scene`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Kind::Hello => "hello",
            Kind::LoadScene => "load_scene",
            Kind::Render => "render",
            Kind::GeodesicDistance => "geodesic_distance",
            Kind::FindPath => "find_path",
            Kind::IsNavigable => "is_navigable",
            Kind::SnapPoint => "snap_point",
            Kind::RandomNavigablePoint => "random_navigable_point",
            Kind::Bounds => "bounds",
            Kind::SemanticObjects => "semantic_objects",
            Kind::Shutdown => "shutdown",
        }
    }
}

impl fmt::Display for Kind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The status codes of `HabitatResponseHeader::status`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Status {
    /// 0: success.
    Ok,
    /// 1: malformed body or field.
    BadRequest,
    /// 2: the header's kind is unknown.
    UnknownKind,
    /// 3: the header's protocol is not the server's.
    ProtocolMismatch,
    /// 4: a scene query before any `load_scene`.
    NoScene,
    /// 5: a scene, navmesh or dataset file missing, or habitat failed to load it.
    SceneLoadFailed,
    /// 6: no path.
    Unreachable,
    /// 7: nothing navigable near the point.
    OffNavmesh,
    /// 8: the random point sampler failed.
    SampleFailed,
    /// 9: habitat failed to render.
    RenderFailed,
    /// 10: any other exception on the server.
    Internal,
    /// A code this crate does not know.
    Other(u32),
}

impl Status {
    /// The status of a wire code.
    pub fn from_code(code: u32) -> Self {
        match code {
            0 => Status::Ok,
            1 => Status::BadRequest,
            2 => Status::UnknownKind,
            3 => Status::ProtocolMismatch,
            4 => Status::NoScene,
            5 => Status::SceneLoadFailed,
            6 => Status::Unreachable,
            7 => Status::OffNavmesh,
            8 => Status::SampleFailed,
            9 => Status::RenderFailed,
            10 => Status::Internal,
            other => Status::Other(other),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_layouts_match_the_documented_sizes() {
        assert_eq!(std::mem::size_of::<HabitatRequestHeader>(), 16);
        assert_eq!(std::mem::size_of::<HabitatResponseHeader>(), 24);
        assert_eq!(std::mem::size_of::<HabitatFrameHeader>(), 160);
        assert_eq!(std::mem::align_of::<HabitatFrameHeader>(), 8);
        assert_eq!(std::mem::offset_of!(HabitatFrameHeader, agent_position), 80);
        assert_eq!(std::mem::offset_of!(HabitatFrameHeader, fx), 136);
        assert_eq!(std::mem::offset_of!(HabitatFrameHeader, scene_epoch), 156);
        // SAFETY: type_name only returns the static name given to the derive.
        let name = unsafe { <HabitatFrameHeader as ZeroCopySend>::type_name() };
        assert_eq!(name, "ScopeHabitatFrameHeader");
    }

    #[test]
    fn status_codes_round_trip() {
        assert_eq!(Status::from_code(6), Status::Unreachable);
        assert_eq!(Status::from_code(42), Status::Other(42));
    }
}
