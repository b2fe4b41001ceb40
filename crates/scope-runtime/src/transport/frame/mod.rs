//! Frame channels: camera frames (depth, instance ids, RGB) with their pose and intrinsics,
//! rendered straight into a loaned sample.
//!
//! A frame channel is a blob channel with [`FrameHeader`] as user header and a payload of
//! exactly `11 · width · height` bytes laid out as three planes (see [`FrameHeader`]); the
//! publisher sizes its samples for the channel's maximum frame and lends each one at the size
//! of the frame in hand.
//!
//! A loan waits until the subscriber's buffer has room (as every blob channel's does), so with
//! a buffer of one frame a channel draws into two samples: the one perception reads and the
//! one being drawn. A renderer that loaned ahead would draw into a third, and each sample a
//! channel ever uses costs the first touch of its pages: 18 MB of page faults at 1280².
//!
//! A frame a world holds in memory of its own ([`HeldFrame`]: the habitat-sim bridge's
//! shared-memory sample) travels the same channel without a copy: [`FramePublisher::send_held`]
//! passes the box, not the pixels, through a bounded queue of the channel's buffer size, and
//! the subscriber hands it out as a [`ReceivedFrame`] like any other. A publisher sends all its
//! frames one way or the other (mixing would lose their order), which it enforces.

use super::TransportError;
use super::channel::{BlobHeader, BlobLoan, BlobPublisher, BlobSubscriber, ReceivedBlob};
use iceoryx2::prelude::ZeroCopySend;
use scope_core::world::{FrameBuffers, FrameView, HeldFrame};
use scope_core::{PinholeIntrinsics, Pose, QuatXyzw, Vec3};
use std::fmt;
use std::ops::Range;
use std::sync::atomic::{AtomicU8, Ordering};
use tokio::sync::mpsc;

/// A held frame on its way: the header the sender gave it and the frame itself.
type HeldDelivery = (FrameHeader, Box<dyn HeldFrame>);

/// The held-frame queue of a new channel: capacity `buffer` (at least 1), like the samples.
pub(super) fn held_queue(buffer: usize) -> (HeldSender, HeldReceiver) {
    let (tx, rx) = mpsc::channel(buffer.max(1));
    (HeldSender(tx), HeldReceiver(rx))
}

/// The sending end of a channel's held-frame queue.
#[derive(Debug)]
pub(super) struct HeldSender(mpsc::Sender<HeldDelivery>);

/// The receiving end of a channel's held-frame queue.
#[derive(Debug)]
pub(super) struct HeldReceiver(mpsc::Receiver<HeldDelivery>);

/// How a publisher has sent so far (`FramePublisher::mode`).
const MODE_NONE: u8 = 0;
const MODE_SAMPLES: u8 = 1;
const MODE_HELD: u8 = 2;

/// The header in front of a frame. `#[repr(C)]`, 80 bytes, no implicit padding.
///
/// # Payload layout
///
/// With `n = width · height` pixels, the payload is `11 · n` bytes, 8-byte aligned, holding
/// three planes, each row-major with the top row first:
///
/// | bytes          | plane      | element                                            |
/// |----------------|------------|----------------------------------------------------|
/// | `0 .. 4n`      | depth      | `f32`, native endian, metres along the camera's −z |
/// | `4n .. 8n`     | instance   | `u32`, native endian, 0 where nothing is seen      |
/// | `8n .. 11n`    | rgb        | 3 × `u8` per pixel                                 |
///
/// Depth and instance come first so both stay 4-byte aligned for every frame size.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct FrameHeader {
    /// Sequence number of the frame on its channel (set by the sender).
    pub seq: u64,
    /// Episode index in the run.
    pub episode: u32,
    /// Step of the episode.
    pub step: u32,
    /// Index of this view within the step (0-based).
    pub view: u32,
    /// Views rendered in this step.
    pub views_in_step: u32,
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Camera position, habitat frame (metres).
    pub position: [f32; 3],
    /// Camera orientation `world_from_camera` as a unit quaternion `[x, y, z, w]` (habitat
    /// frame; the camera looks along its −z).
    pub rotation_xyzw: [f32; 4],
    /// Horizontal focal length (pixels).
    pub fx: f32,
    /// Vertical focal length (pixels).
    pub fy: f32,
    /// Principal point, horizontal (pixels from the left edge).
    pub cx: f32,
    /// Principal point, vertical (pixels from the top edge).
    pub cy: f32,
    /// Always 0; makes the 8-byte alignment padding explicit.
    pub reserved: u32,
}

impl BlobHeader for FrameHeader {}

impl FrameHeader {
    /// Payload bytes per pixel: 4 (depth) + 4 (instance) + 3 (RGB).
    pub const BYTES_PER_PIXEL: usize = 11;

    /// A header for a frame of a camera at `pose` (`world_from_camera`, habitat frame) with
    /// intrinsics `k` (which also give width and height).
    pub fn new(
        seq: u64,
        episode: u32,
        step: u32,
        view: u32,
        views_in_step: u32,
        pose: &Pose,
        k: &PinholeIntrinsics,
    ) -> Self {
        let t = pose.translation.vector;
        Self {
            seq,
            episode,
            step,
            view,
            views_in_step,
            width: k.width,
            height: k.height,
            position: [t.x, t.y, t.z],
            rotation_xyzw: QuatXyzw::from_unit(&pose.rotation).0,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            reserved: 0,
        }
    }

    /// The camera pose `world_from_camera` (habitat frame). A rotation that is not a valid
    /// quaternion (zero norm or non-finite, e.g. a default header) yields the identity
    /// rotation.
    pub fn pose(&self) -> Pose {
        let rotation = QuatXyzw(self.rotation_xyzw)
            .to_unit()
            .unwrap_or_else(|_| Pose::identity().rotation);
        let [x, y, z] = self.position;
        Pose::from_parts(Vec3::new(x, y, z).into(), rotation)
    }

    /// The camera intrinsics (size, focal lengths and principal point in pixels).
    pub fn intrinsics(&self) -> PinholeIntrinsics {
        PinholeIntrinsics {
            width: self.width,
            height: self.height,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
        }
    }

    /// Pixels in the frame (`width · height`).
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Payload length in bytes (`11 · width · height`), `None` on overflow.
    pub fn payload_len(&self) -> Option<usize> {
        self.pixel_count().checked_mul(Self::BYTES_PER_PIXEL)
    }
}

/// Splits a frame payload of `n` pixels into its depth, instance and RGB planes.
fn planes(bytes: &[u8], n: usize) -> (&[f32], &[u32], &[u8]) {
    let (depth, rest) = bytes.split_at(4 * n);
    let (instance, rgb) = rest.split_at(4 * n);
    (
        bytemuck::cast_slice(depth),
        bytemuck::cast_slice(instance),
        rgb,
    )
}

/// The sending side of a frame channel. `Send`.
#[derive(Debug)]
pub struct FramePublisher {
    blob: BlobPublisher<FrameHeader>,
    held: HeldSender,
    /// [`MODE_NONE`] until the first frame, then how this publisher sends.
    mode: AtomicU8,
    max_width: u32,
    max_height: u32,
}

impl FramePublisher {
    pub(super) fn new(
        blob: BlobPublisher<FrameHeader>,
        held: HeldSender,
        max_width: u32,
        max_height: u32,
    ) -> Self {
        Self {
            blob,
            held,
            mode: AtomicU8::new(MODE_NONE),
            max_width,
            max_height,
        }
    }

    /// Fixes how this publisher sends (`mode`) at its first frame; refuses the other way later.
    fn settle(&self, mode: u8) -> Result<(), TransportError> {
        match self
            .mode
            .compare_exchange(MODE_NONE, mode, Ordering::AcqRel, Ordering::Acquire)
        {
            Ok(_) => Ok(()),
            Err(m) if m == mode => Ok(()),
            Err(_) => Err(TransportError::BadFrame {
                channel: self.channel().to_owned(),
                detail: "a channel carries either rendered samples or held frames, not both \
                         (their order would be lost)"
                    .to_owned(),
            }),
        }
    }

    /// Sends a frame the world holds (read in place by the subscriber; only the box moves)
    /// with `header`, whose size must be the frame's. Waits while the channel's queue is full
    /// (as the renderer waits for a free sample). Call it from a blocking thread (the Env
    /// actor's blocking pool), not from async code.
    ///
    /// # Errors
    /// [`TransportError::BadFrame`] when the header's size is not the frame's, the planes do not
    /// fit it, or this publisher has sent rendered samples before;
    /// [`TransportError::NoSubscriber`] when the subscriber is gone.
    pub fn send_held(
        &self,
        header: FrameHeader,
        frame: Box<dyn HeldFrame>,
    ) -> Result<(), TransportError> {
        let bad = |detail: String| TransportError::BadFrame {
            channel: self.channel().to_owned(),
            detail,
        };
        let view = frame.view();
        if (view.width, view.height) != (header.width, header.height) {
            return Err(bad(format!(
                "a held {}x{} frame sent with a {}x{} header",
                view.width, view.height, header.width, header.height
            )));
        }
        view.check().map_err(|e| bad(e.to_string()))?;
        self.settle(MODE_HELD)?;
        self.held
            .0
            .blocking_send((header, frame))
            .map_err(|_| TransportError::NoSubscriber {
                channel: self.channel().to_owned(),
            })
    }

    /// The channel's name.
    pub fn channel(&self) -> &str {
        self.blob.channel()
    }

    /// The largest frame (width, height in pixels) the channel carries.
    pub fn max_size(&self) -> (u32, u32) {
        (self.max_width, self.max_height)
    }

    /// Loans a sample for a `header.width × header.height` frame, header in place, once the
    /// subscriber's buffer has room for it ([`BlobPublisher::loan`]: call it from a blocking
    /// thread). The planes hold stale bytes of an earlier frame (zeros at first): the
    /// renderer overwrites every pixel.
    ///
    /// # Errors
    /// [`TransportError::TooLarge`] when the frame is wider or taller than the channel's
    /// maximum, [`TransportError::Loan`] when no sample is free, [`TransportError::BadFrame`]
    /// when this publisher has sent held frames before.
    pub fn loan(&self, header: FrameHeader) -> Result<FrameLoan, TransportError> {
        self.settle(MODE_SAMPLES)?;
        let len = header.payload_len();
        match len {
            Some(len) if header.width <= self.max_width && header.height <= self.max_height => {
                Ok(FrameLoan {
                    blob: self.blob.loan(header, len)?,
                })
            }
            _ => Err(TransportError::TooLarge {
                channel: self.channel().to_owned(),
                requested: len.unwrap_or(usize::MAX),
                max: self.blob.max_bytes(),
            }),
        }
    }
}

/// A loaned frame sample: render into [`FrameLoan::buffers`], then [`FrameLoan::send`].
/// Dropping it unsent returns the sample. `Send`.
#[derive(Debug)]
pub struct FrameLoan {
    blob: BlobLoan<FrameHeader>,
}

impl FrameLoan {
    /// The three planes as slices into the sample's shared memory (the renderer writes here;
    /// no copy), sized for the header's width × height.
    pub fn buffers(&mut self) -> FrameBuffers<'_> {
        let n = self.blob.header().pixel_count();
        let bytes = self.blob.bytes();
        let (depth, rest) = bytes.split_at_mut(4 * n);
        let (instance, rgb) = rest.split_at_mut(4 * n);
        // The loan has exactly 11·n bytes and starts 8-byte aligned (checked when loaned), so
        // both 4n-byte planes are 4-byte aligned and whole: the casts cannot fail.
        FrameBuffers {
            rgb,
            depth_m: bytemuck::cast_slice_mut(depth),
            instance: bytemuck::cast_slice_mut(instance),
        }
    }

    /// The frame's header.
    pub fn header(&self) -> &FrameHeader {
        self.blob.header()
    }

    /// Address range of the sample payload (all three planes) in this process.
    pub fn payload_range(&self) -> Range<usize> {
        self.blob.payload_range()
    }

    /// Sends the frame and notifies the subscriber.
    ///
    /// # Errors
    /// [`TransportError::NoSubscriber`] when it reached no subscriber (past the fd limit a send
    /// silently reaches nobody), [`TransportError::Send`] / [`TransportError::Notify`] when
    /// iceoryx2 fails.
    pub fn send(self) -> Result<(), TransportError> {
        self.blob.send()
    }
}

/// The receiving side of a frame channel. `Send`; [`FrameSubscriber::recv`] needs a tokio
/// runtime with I/O enabled.
#[derive(Debug)]
pub struct FrameSubscriber {
    blob: BlobSubscriber<FrameHeader>,
    held: HeldReceiver,
}

impl FrameSubscriber {
    pub(super) fn new(blob: BlobSubscriber<FrameHeader>, held: HeldReceiver) -> Self {
        Self { blob, held }
    }

    /// The channel's name.
    pub fn channel(&self) -> &str {
        self.blob.channel()
    }

    /// Waits (async, tokio `AsyncFd` on the paired event listener: no polling, no blocking of
    /// the runtime thread) for the next frame, a rendered sample or a held frame. Cancel-safe.
    ///
    /// # Errors
    /// [`TransportError::BadFrame`] for a payload that does not match its header,
    /// [`TransportError::Receive`] as [`BlobSubscriber::recv`].
    pub async fn recv(&mut self) -> Result<ReceivedFrame, TransportError> {
        tokio::select! {
            biased;
            Some((header, frame)) = self.held.0.recv() => Ok(ReceivedFrame {
                header,
                planes: Planes::Held(frame),
            }),
            blob = self.blob.recv() => ReceivedFrame::check(blob?),
        }
    }

    /// Takes the next frame if one is there, without waiting.
    ///
    /// # Errors
    /// As [`FrameSubscriber::recv`].
    pub fn try_recv(&mut self) -> Result<Option<ReceivedFrame>, TransportError> {
        if let Ok((header, frame)) = self.held.0.try_recv() {
            return Ok(Some(ReceivedFrame {
                header,
                planes: Planes::Held(frame),
            }));
        }
        self.blob.try_recv()?.map(ReceivedFrame::check).transpose()
    }
}

/// Where a received frame's planes are.
enum Planes {
    /// A sample of the channel, in its shared memory.
    Sample(ReceivedBlob<FrameHeader>),
    /// A frame the world holds (checked against the header when sent).
    Held(Box<dyn HeldFrame>),
}

/// A received frame, read in place: a sample in the channel's shared memory (returned to the
/// publisher when dropped) or a frame the world holds (given back to it when dropped). `Send`;
/// `Debug` prints the header and plane lengths, not pixels.
pub struct ReceivedFrame {
    header: FrameHeader,
    planes: Planes,
}

impl fmt::Debug for ReceivedFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v = self.view();
        f.debug_struct("ReceivedFrame")
            .field("held", &matches!(self.planes, Planes::Held(_)))
            .field("header", self.header())
            .field("rgb_len", &v.rgb.len())
            .field("rgb_channels", &v.rgb_channels)
            .field("depth_len", &v.depth_m.len())
            .field("instance_len", &v.instance.len())
            .finish()
    }
}

impl ReceivedFrame {
    /// Accepts a sample whose payload length and alignment fit its header.
    fn check(blob: ReceivedBlob<FrameHeader>) -> Result<Self, TransportError> {
        let header = *blob.header();
        let bytes = blob.bytes();
        let problem = match header.payload_len() {
            None => Some(format!(
                "{}x{} pixels overflow",
                header.width, header.height
            )),
            Some(len) if len != bytes.len() => Some(format!(
                "a {}x{} frame needs {len} bytes, the sample has {}",
                header.width,
                header.height,
                bytes.len()
            )),
            Some(_) if !(bytes.as_ptr() as usize).is_multiple_of(4) => {
                Some("payload is not 4-byte aligned".to_owned())
            }
            Some(_) => None,
        };
        match problem {
            Some(detail) => Err(TransportError::BadFrame {
                channel: blob.channel().to_owned(),
                detail,
            }),
            None => Ok(Self {
                header,
                planes: Planes::Sample(blob),
            }),
        }
    }

    /// The frame's header.
    pub fn header(&self) -> &FrameHeader {
        &self.header
    }

    /// Whether the frame is one a world holds (sent with [`FramePublisher::send_held`]).
    pub fn is_held(&self) -> bool {
        matches!(self.planes, Planes::Held(_))
    }

    /// The three planes, read in place (colour: RGB from a sample, as the world renders it —
    /// RGB or RGBA — from a held frame).
    pub fn view(&self) -> FrameView<'_> {
        match &self.planes {
            Planes::Sample(blob) => {
                let (depth_m, instance, rgb) = planes(blob.bytes(), self.header.pixel_count());
                FrameView {
                    width: self.header.width,
                    height: self.header.height,
                    rgb,
                    rgb_channels: 3,
                    depth_m,
                    instance,
                }
            }
            Planes::Held(frame) => frame.view(),
        }
    }

    /// Planar depth (metres along the camera's −z), row-major.
    pub fn depth_m(&self) -> &[f32] {
        self.view().depth_m
    }

    /// Instance id per pixel (0 where nothing is seen), row-major.
    pub fn instance(&self) -> &[u32] {
        self.view().instance
    }

    /// Address range of the sample payload (all three planes) in this process; `None` for a
    /// held frame, whose planes the world places.
    pub fn payload_range(&self) -> Option<Range<usize>> {
        match &self.planes {
            Planes::Sample(blob) => Some(blob.payload_range()),
            Planes::Held(_) => None,
        }
    }
}

#[cfg(test)]
mod tests;
