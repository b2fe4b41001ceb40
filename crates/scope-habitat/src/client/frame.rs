//! Replies and frames as the client hands them on: [`RawReply`], [`FrameInfo`], and
//! [`BridgeFrame`], a render read in place in its shared-memory sample.

use super::*;
use scope_core::world::{FrameView, HeldFrame};

/// A sample of `P/frames` as the client's subscriber receives it (the `ipc_threadsafe` service
/// variant, payload `[u8]`, user header [`HabitatFrameHeader`]). A subscriber opened outside
/// [`BridgeClient`] (the frame-handoff benchmark's) turns its samples into [`BridgeFrame`]s with
/// [`BridgeFrame::from_sample`].
pub type FrameSample = Sample<Svc, [u8], HabitatFrameHeader>;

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
/// The planes were checked by [`BridgeFrame::from_sample`] (length, bounds, alignment), which
/// [`BridgeClient::take_frame`] calls.
#[derive(Debug)]
pub struct BridgeFrame {
    pub(super) header: HabitatFrameHeader,
    pub(super) depth: std::ops::Range<usize>,
    pub(super) semantic: std::ops::Range<usize>,
    pub(super) rgb: std::ops::Range<usize>,
    pub(super) sample: FrameSample,
}

impl BridgeFrame {
    /// Checks a frame sample's header against the expected size `width × height` — each plane
    /// has its length (`4·n`, `4·n`, `4·n` bytes), lies inside the payload and is aligned for
    /// its element type — and keeps the sample, whose planes are then read in place. The
    /// request id and sequence number are the caller's to match ([`BridgeClient::take_frame`]
    /// does).
    ///
    /// # Errors
    /// [`BridgeError::BadReply`] (kind `render`) when the header does not match the size or the
    /// payload.
    pub fn from_sample(sample: FrameSample, width: u32, height: u32) -> Result<Self, BridgeError> {
        let h = *sample.user_header();
        let bad = |detail: String| BridgeError::BadReply {
            kind: Kind::Render,
            detail,
        };
        if (h.width, h.height) != (width, height) {
            return Err(bad(format!(
                "frame is {}x{}, expected {width}x{height}",
                h.width, h.height
            )));
        }
        let n = width as usize * height as usize;
        let payload: &[u8] = sample.payload();
        let plane = |name: &str, off: u64, len: u64, want: usize, align: usize| {
            let (off, len) = (off as usize, len as usize);
            if len != want {
                return Err(bad(format!("{name} plane is {len} bytes, expected {want}")));
            }
            let bytes = payload.get(off..off.saturating_add(len)).ok_or_else(|| {
                bad(format!(
                    "{name} plane {off}+{len} exceeds the payload of {} bytes",
                    payload.len()
                ))
            })?;
            if !(bytes.as_ptr() as usize).is_multiple_of(align) {
                return Err(bad(format!(
                    "{name} plane at {off} is not {align}-byte aligned"
                )));
            }
            Ok(off..off + len)
        };
        let depth = plane("depth", h.depth_offset, h.depth_len, 4 * n, 4)?;
        let semantic = plane("semantic", h.semantic_offset, h.semantic_len, 4 * n, 4)?;
        let rgb = plane("rgb", h.rgb_offset, h.rgb_len, COLOR_CHANNELS * n, 1)?;
        debug_assert!(payload.len() >= FRAME_BYTES_PER_PIXEL * n);
        Ok(BridgeFrame {
            header: h,
            depth,
            semantic,
            rgb,
            sample,
        })
    }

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

    /// Colour, RGBA (4 bytes per pixel, alpha as habitat rendered it), row-major, top row
    /// first.
    pub fn rgba(&self) -> &[u8] {
        &self.sample.payload()[self.rgb.clone()]
    }

    /// Copies the planes into `out`, which must hold this frame's pixel count in each plane
    /// (RGB: 3 bytes per pixel): depth, instance ids (zeros without semantic data) and colour
    /// with the alpha dropped. Planes of another length are filled as far as both reach.
    pub fn copy_into(&self, out: FrameBuffers<'_>) {
        for (to, from) in out.depth_m.iter_mut().zip(self.depth_m()) {
            *to = *from;
        }
        if self.has_semantic() {
            for (to, from) in out.instance.iter_mut().zip(self.instance()) {
                *to = *from;
            }
        } else {
            out.instance.fill(0);
        }
        for (to, from) in out
            .rgb
            .chunks_exact_mut(3)
            .zip(self.rgba().chunks_exact(COLOR_CHANNELS))
        {
            to.copy_from_slice(&from[..3]);
        }
    }

    /// The three planes as a [`FrameView`] (colour RGBA), read in place.
    pub fn view(&self) -> FrameView<'_> {
        FrameView {
            width: self.header.width,
            height: self.header.height,
            rgb: self.rgba(),
            rgb_channels: COLOR_CHANNELS,
            depth_m: self.depth_m(),
            instance: self.instance(),
        }
    }
}

/// A bridge frame is what `HabitatWorld::render_held` lends out: perception reads the planes
/// in the bridge's shared-memory sample, which goes back to the bridge when the frame drops.
impl HeldFrame for BridgeFrame {
    fn view(&self) -> FrameView<'_> {
        BridgeFrame::view(self)
    }
}
