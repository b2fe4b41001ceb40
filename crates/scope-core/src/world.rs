//! What an agent may ask of a world.
//!
//! [`World`] is the one seam between everything above (mapping, the agent, the runtime, the
//! evaluation) and whatever simulates the house: the embedded ray-cast simulator of `scope-sim`
//! and the habitat-sim bridge of `scope-habitat`. It renders observations into buffers the
//! caller owns (so they can be shared-memory samples) or, for a world whose frames arrive in
//! memory of its own, lends them out in place ([`World::render_held`]); it answers geodesic and
//! navigability queries, moves the agent along a path without crossing walls, and exposes the
//! ground-truth objects that episode goals refer to. All positions are in the habitat frame
//! (metres, y up); y of a floor point is the floor height.

use crate::camera::PinholeIntrinsics;
use crate::frame::{Point3, Pose};
use crate::ids::{InstanceId, SceneId};
use serde::{Deserialize, Serialize};

/// Errors a world reports.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldError {
    /// A caller-provided buffer does not match the image size.
    #[error("{channel} buffer holds {got} elements but a {width}x{height} image needs {expected}")]
    BufferSize {
        /// Which channel (`rgb`, `depth`, `instance`).
        channel: &'static str,
        /// Image width (pixels).
        width: u32,
        /// Image height (pixels).
        height: u32,
        /// Elements needed.
        expected: usize,
        /// Elements provided.
        got: usize,
    },
    /// A point that is not on (or near) the navigable floor of the house.
    #[error("point ({x:.2}, {y:.2}, {z:.2}) is outside the navigable area of the house")]
    OffMap {
        /// x (metres).
        x: f32,
        /// y (metres).
        y: f32,
        /// z (metres).
        z: f32,
    },
    /// A camera placed outside the house's bounds.
    #[error("camera at ({x:.2}, {y:.2}, {z:.2}) is outside the house bounds")]
    PoseOutside {
        /// x (metres).
        x: f32,
        /// y (metres).
        y: f32,
        /// z (metres).
        z: f32,
    },
    /// No navigable path joins the two places.
    #[error("no navigable path between the points")]
    Unreachable,
    /// An instance id the world does not know.
    #[error("unknown instance id {0}")]
    UnknownInstance(InstanceId),
    /// A world served by another process (the habitat-sim bridge, crate `scope-habitat`)
    /// failed in a way none of the variants above describes: the request timed out, the bridge
    /// went away, or it answered with another error. The message names the request and cause.
    #[error("world backend failed: {message}")]
    Bridge {
        /// What failed and why.
        message: String,
    },
}

impl WorldError {
    /// An [`WorldError::OffMap`] for a point.
    pub fn off_map(p: &Point3) -> Self {
        WorldError::OffMap {
            x: p.x,
            y: p.y,
            z: p.z,
        }
    }
}

/// Mutable views of the three channels of one frame, row-major, top row first.
#[derive(Debug)]
pub struct FrameBuffers<'a> {
    /// RGB, 3 bytes per pixel.
    pub rgb: &'a mut [u8],
    /// Planar depth (distance along the camera's −z axis, metres); the miss value where no
    /// surface is seen.
    pub depth_m: &'a mut [f32],
    /// Instance id per pixel; 0 where no surface is seen.
    pub instance: &'a mut [u32],
}

impl FrameBuffers<'_> {
    /// Checks that the buffers fit an image of `intrinsics`' size.
    ///
    /// # Errors
    /// [`WorldError::BufferSize`] naming the first channel of the wrong length.
    pub fn check(&self, intrinsics: &PinholeIntrinsics) -> Result<(), WorldError> {
        let n = intrinsics.pixel_count();
        let (width, height) = (intrinsics.width, intrinsics.height);
        for (channel, got, expected) in [
            ("rgb", self.rgb.len(), 3 * n),
            ("depth", self.depth_m.len(), n),
            ("instance", self.instance.len(), n),
        ] {
            if got != expected {
                return Err(WorldError::BufferSize {
                    channel,
                    width,
                    height,
                    expected,
                    got,
                });
            }
        }
        Ok(())
    }
}

/// A ground-truth object of the world, as episode goals and success checks see it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectInfo {
    /// Instance id (as in the renderer's instance channel).
    pub instance: InstanceId,
    /// Category name (the priors' vocabulary, e.g. `kitchen_counter`).
    pub category: String,
    /// Centre of the object's bounding box (metres, habitat frame).
    pub center: Point3,
    /// Full extents of the object's axis-aligned bounding box (metres: x, y, z).
    pub extent_m: [f32; 3],
}

/// Read-only views of the three channels of one rendered frame, row-major, top row first:
/// what [`World::render_held`] lends out, read where the world keeps it.
#[derive(Clone, Copy, Debug)]
pub struct FrameView<'a> {
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Colour, [`FrameView::rgb_channels`] bytes per pixel: R, G, B (and an alpha byte that
    /// readers ignore when there are 4).
    pub rgb: &'a [u8],
    /// Bytes per pixel of [`FrameView::rgb`]: 3 (RGB) or 4 (RGBA, as habitat-sim renders).
    pub rgb_channels: usize,
    /// Planar depth (distance along the camera's −z axis, metres); 0 or the miss value where
    /// no surface is seen.
    pub depth_m: &'a [f32],
    /// Instance id per pixel; 0 where no surface is seen or nothing is known.
    pub instance: &'a [u32],
}

impl FrameView<'_> {
    /// Pixels in the frame (`width · height`).
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Checks that the planes fit the frame's size and that the colour has 3 or 4 channels.
    ///
    /// # Errors
    /// [`WorldError::BufferSize`] naming the first plane of the wrong length.
    pub fn check(&self) -> Result<(), WorldError> {
        let n = self.pixel_count();
        let channels_ok = matches!(self.rgb_channels, 3 | 4);
        for (channel, got, expected) in [
            ("rgb", self.rgb.len(), self.rgb_channels * n),
            ("depth", self.depth_m.len(), n),
            ("instance", self.instance.len(), n),
        ] {
            if got != expected || (channel == "rgb" && !channels_ok) {
                return Err(WorldError::BufferSize {
                    channel,
                    width: self.width,
                    height: self.height,
                    expected: if channels_ok { expected } else { 3 * n },
                    got,
                });
            }
        }
        Ok(())
    }
}

/// A rendered frame a world keeps in memory of its own and lends out until it is dropped —
/// for the habitat-sim bridge, the shared-memory sample the bridge process wrote, so the
/// frame reaches perception without a copy. `Send`: it moves from the renderer's thread to
/// the consumer's.
pub trait HeldFrame: Send + std::fmt::Debug {
    /// The frame's planes, read in place.
    fn view(&self) -> FrameView<'_>;
}

/// A frame in buffers of its own, row-major, top row first: what a world lends out when the
/// view is not in memory it keeps (a view cut to another size, a copy), and a test's frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OwnedFrame {
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Colour, `rgb_channels` bytes per pixel (RGB, or RGBA whose alpha readers ignore).
    pub rgb: Vec<u8>,
    /// Bytes per pixel of `rgb`: 3 or 4.
    pub rgb_channels: usize,
    /// Planar depth (metres along the camera's −z).
    pub depth_m: Vec<f32>,
    /// Instance id per pixel; 0 where nothing is seen.
    pub instance: Vec<u32>,
}

impl OwnedFrame {
    /// A black RGB frame (depth 0, instance 0) of the size of `k`.
    pub fn zeroed(k: &PinholeIntrinsics) -> Self {
        let n = k.pixel_count();
        Self {
            width: k.width,
            height: k.height,
            rgb: vec![0; 3 * n],
            rgb_channels: 3,
            depth_m: vec![0.0; n],
            instance: vec![0; n],
        }
    }

    /// Mutable views of the three channels, for [`World::render`] (which writes RGB: the
    /// frame must have 3 colour channels, else [`FrameBuffers::check`] refuses it).
    pub fn buffers(&mut self) -> FrameBuffers<'_> {
        FrameBuffers {
            rgb: &mut self.rgb,
            depth_m: &mut self.depth_m,
            instance: &mut self.instance,
        }
    }
}

impl HeldFrame for OwnedFrame {
    fn view(&self) -> FrameView<'_> {
        FrameView {
            width: self.width,
            height: self.height,
            rgb: &self.rgb,
            rgb_channels: self.rgb_channels,
            depth_m: &self.depth_m,
            instance: &self.instance,
        }
    }
}

/// The result of moving along a path.
#[derive(Clone, Debug, PartialEq)]
pub struct MoveOutcome {
    /// Where the agent ended (metres, on the floor).
    pub position: Point3,
    /// Length actually travelled (metres, sum of straight segments).
    pub travelled_m: f32,
    /// Whether the agent reached the requested target.
    pub arrived: bool,
}

/// What an agent may ask of a world. Implementations are shared between threads.
pub trait World: Send + Sync + std::fmt::Debug {
    /// The scene's name.
    fn scene_id(&self) -> &SceneId;

    /// The navigable floor area (m²), which sets the GOAT step budget.
    fn navigable_area_m2(&self) -> f32;

    /// Renders the view of a camera at `world_from_camera` (looking along its −z) into `out`.
    ///
    /// # Errors
    /// [`WorldError::BufferSize`] for buffers that do not fit `intrinsics`,
    /// [`WorldError::PoseOutside`] for a camera outside the house.
    fn render(
        &self,
        world_from_camera: &Pose,
        intrinsics: &PinholeIntrinsics,
        out: FrameBuffers<'_>,
    ) -> Result<(), WorldError>;

    /// Renders the view of a camera at `world_from_camera` into memory the world keeps and
    /// lends the frame out ([`HeldFrame`]) instead of writing into the caller's buffers. Worlds
    /// whose frames arrive in memory they do not fill themselves (another process's shared
    /// memory) implement it, and then return `Some` for every camera, so a consumer sees one
    /// path per world; the default is `None`: use [`World::render`].
    ///
    /// # Errors
    /// As [`World::render`].
    fn render_held(
        &self,
        _world_from_camera: &Pose,
        _intrinsics: &PinholeIntrinsics,
    ) -> Result<Option<Box<dyn HeldFrame>>, WorldError> {
        Ok(None)
    }

    /// Whether the agent (a cylinder of the configured radius) can stand at `p`.
    fn is_navigable(&self, p: &Point3) -> bool;

    /// The navigable point nearest to `p` (within the configured snap radius).
    ///
    /// # Errors
    /// [`WorldError::OffMap`] when nothing navigable is near.
    fn snap_point(&self, p: &Point3) -> Result<Point3, WorldError>;

    /// Geodesic distance (metres) from `from` to the nearest of `targets`.
    ///
    /// # Errors
    /// [`WorldError::OffMap`] when `from` is off the floor, [`WorldError::Unreachable`] when no
    /// target can be reached.
    fn geodesic_distance(&self, from: &Point3, targets: &[Point3]) -> Result<f32, WorldError>;

    /// The shortest navigable path from `from` to `to` as a polyline of floor points (first point
    /// `from` snapped, last point `to` snapped).
    ///
    /// # Errors
    /// As [`World::geodesic_distance`].
    fn shortest_path(&self, from: &Point3, to: &Point3) -> Result<Vec<Point3>, WorldError>;

    /// Moves from `from` towards `to` along the shortest path, travelling at most `max_hop_m`
    /// metres and never through a wall.
    ///
    /// # Errors
    /// As [`World::shortest_path`].
    fn move_towards(
        &self,
        from: &Point3,
        to: &Point3,
        max_hop_m: f32,
    ) -> Result<MoveOutcome, WorldError>;

    /// The ground-truth object with this instance id.
    ///
    /// # Errors
    /// [`WorldError::UnknownInstance`].
    fn object(&self, id: InstanceId) -> Result<ObjectInfo, WorldError>;

    /// Every ground-truth object of the world (furniture and small objects, not structure).
    fn objects(&self) -> Vec<ObjectInfo>;

    /// The category of any id the instance channel can carry: objects and structure alike
    /// (`wall`, `floor`, `ceiling`, `door`, … — the detector skips background classes by
    /// these names). `None` for 0 (nothing seen) and for ids the world does not know.
    fn category_of(&self, id: InstanceId) -> Option<&str>;

    /// The room type the floor point `(x, z)` (metres, habitat frame) lies in, snake case in
    /// the priors' vocabulary (`living_room`), for the surrogate VLM's grounding. `None` when
    /// the world does not know its rooms (HM3D names no rooms), which is the default.
    fn room_type_at(&self, _x: f32, _z: f32) -> Option<String> {
        None
    }
}

/// Where an episode gets its world from when it starts, and gives it back when it ends.
///
/// The embedded simulator builds its worlds before a run ([`BuiltWorld`]: every episode of the
/// scene shares one); a world served by another process (a habitat-sim bridge) is leased from
/// a bounded pool for the length of one episode, so that only as many bridges run as episodes
/// are in flight. `acquire` may block (starting a process, loading a scene): callers run it
/// off the async threads.
pub trait WorldSource: Send + Sync + std::fmt::Debug {
    /// The scene this source gives worlds of.
    fn scene_id(&self) -> &SceneId;

    /// A world for one episode.
    ///
    /// # Errors
    /// Whatever stopped the world from being made ready (for a bridge: it did not start, its
    /// version is wrong, the scene did not load), as a [`WorldError`] naming the cause.
    fn acquire(&self) -> Result<std::sync::Arc<dyn World>, WorldError>;

    /// Gives back a world [`WorldSource::acquire`] returned. `healthy` is false when the
    /// episode failed because of the world (e.g. its bridge died or hung): the source then
    /// discards it instead of reusing it.
    fn release(&self, world: std::sync::Arc<dyn World>, healthy: bool);
}

/// A [`WorldSource`] over one world built in advance and shared by every episode of its scene
/// (the embedded simulator). `release` keeps nothing: the world lives as long as the source.
#[derive(Clone)]
pub struct BuiltWorld {
    scene: SceneId,
    world: std::sync::Arc<dyn World>,
}

impl BuiltWorld {
    /// The source of `world`.
    pub fn new(world: std::sync::Arc<dyn World>) -> Self {
        Self {
            scene: world.scene_id().clone(),
            world,
        }
    }

    /// The world itself.
    pub fn world(&self) -> &std::sync::Arc<dyn World> {
        &self.world
    }
}

impl std::fmt::Debug for BuiltWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BuiltWorld")
            .field("scene", &self.scene)
            .finish_non_exhaustive()
    }
}

impl WorldSource for BuiltWorld {
    fn scene_id(&self) -> &SceneId {
        &self.scene
    }

    fn acquire(&self) -> Result<std::sync::Arc<dyn World>, WorldError> {
        Ok(self.world.clone())
    }

    fn release(&self, _world: std::sync::Arc<dyn World>, _healthy: bool) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_view_checks_its_planes_and_colour_channels() {
        let (rgba, depth, inst) = (vec![0u8; 4 * 6], vec![0f32; 6], vec![0u32; 6]);
        let view = |rgb: &[u8], channels| {
            FrameView {
                width: 3,
                height: 2,
                rgb,
                rgb_channels: channels,
                depth_m: &depth,
                instance: &inst,
            }
            .check()
        };
        assert_eq!(view(&rgba, 4), Ok(()));
        assert_eq!(view(&rgba[..18], 3), Ok(()));
        let Err(WorldError::BufferSize {
            channel,
            expected,
            got,
            ..
        }) = view(&rgba[..18], 4)
        else {
            panic!("18 bytes are not 6 RGBA pixels");
        };
        assert_eq!((channel, expected, got), ("rgb", 24, 18));
        assert!(matches!(
            view(&rgba[..12], 2),
            Err(WorldError::BufferSize { channel: "rgb", .. })
        ));
        let short = FrameView {
            width: 3,
            height: 2,
            rgb: &rgba,
            rgb_channels: 4,
            depth_m: &depth[..5],
            instance: &inst,
        };
        assert!(matches!(
            short.check(),
            Err(WorldError::BufferSize {
                channel: "depth",
                ..
            })
        ));
    }
}
