//! Replies and frames as the client hands them on: [`RawReply`], [`FrameInfo`], and [`HeldFrame`], a render read in place in its shared-memory sample.

use super::*;

/// A reply's header fields and raw body.
#[derive(Clone, Debug, PartialEq)]
pub struct RawReply {
    /// The response header.
    pub header: HabitatResponseHeader,
    /// The body bytes (UTF-8 JSON).
    pub body: Vec<u8>,
}

/// What a render left in the caller's buffers besides the pixels: the poses the bridge used.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameInfo {
    /// The frame's header (poses in the habitat frame, metres; intrinsics in pixels).
    pub header: HabitatFrameHeader,
    /// Whether the semantic plane holds sensor data (else the instance buffer is zeroed).
    pub semantic: bool,
}

/// A received frame: the shared-memory sample of `P/frames`, read in place. It stays valid
/// whatever the bridge renders next, until dropped (at most `frames.borrowed` may be held).
/// The planes were checked by [`BridgeClient::take_frame`] (length, bounds, alignment).
#[derive(Debug)]
pub struct HeldFrame {
    pub(super) header: HabitatFrameHeader,
    pub(super) depth: std::ops::Range<usize>,
    pub(super) semantic: std::ops::Range<usize>,
    pub(super) rgb: std::ops::Range<usize>,
    pub(super) sample: Sample<Svc, [u8], HabitatFrameHeader>,
}

impl HeldFrame {
    /// The frame header (poses in the habitat frame, metres; intrinsics in pixels).
    pub fn header(&self) -> &HabitatFrameHeader {
        &self.header
    }

    /// Whether the semantic plane holds sensor data (else it is all zeros).
    pub fn has_semantic(&self) -> bool {
        self.header.flags & FLAG_SEMANTIC != 0
    }

    /// Planar depth (metres along the camera's −z; 0 where nothing was rendered), row-major,
    /// top row first.
    pub fn depth_m(&self) -> &[f32] {
        // Length and alignment were checked when the frame was taken; empty never happens.
        bytemuck::try_cast_slice(&self.sample.payload()[self.depth.clone()]).unwrap_or(&[])
    }

    /// Instance (semantic) ids, 0 = unknown, row-major, top row first.
    pub fn instance(&self) -> &[u32] {
        bytemuck::try_cast_slice(&self.sample.payload()[self.semantic.clone()]).unwrap_or(&[])
    }

    /// RGB, 3 bytes per pixel, row-major, top row first.
    pub fn rgb(&self) -> &[u8] {
        &self.sample.payload()[self.rgb.clone()]
    }
}
