//! Memory snapshots (METHOD.md §5): clusters of remembered objects, each shown by one frame.
//!
//! Clustering (the same in both modes below) starts from one group and repeatedly takes the
//! largest group (ties: the one with the smallest instance id): when some frame saw *all* of
//! its objects, the group is placed on one of those frames; otherwise it is bisected by 2-means
//! ([`two_means`]) over the objects' top-down centres (x, z; habitat frame, metres) and both
//! halves go back. A single object always has a frame (the one that detected it), so the loop
//! ends. Frames are ranked by the most detected objects, then the highest summed confidence of
//! their detections (`map.snapshot.frame_confidence = "all"`, the default) or of the group's
//! objects only (`"group"`, the reference code), then the earliest. Objects detected in fewer
//! than `map.snapshot.min_detections` frames are in no snapshot (the default 1 keeps every one).
//!
//! - [`SnapshotMemory::update`] (`map.snapshot.incremental = true`, the default; 3D-Mem's
//!   hierarchical clustering is incremental too, `docs/fidelity.md` says where they differ)
//!   keeps the snapshots of the previous call: a snapshot whose frame still saw every one of its
//!   (still remembered) objects stays, with its objects, on that frame; any other is dissolved.
//!   With `map.snapshot.recluster_touched` (the reference code), a snapshot holding an object
//!   whose top-down centre lies within `touched_radius_m` of the agent is dissolved as well, so
//!   the neighbourhood of the agent is clustered afresh on every update. Only the objects in no
//!   kept snapshot — new ones and those of dissolved snapshots — are clustered, starting from
//!   one group of them all. A group is placed on a frame that already backs a snapshot (kept, or made
//!   earlier in this call; with `map.snapshot.prefer_kept_frames = false`, the reference code's
//!   `select_frame`, only made earlier in this call) when one of its candidate frames does, the
//!   best ranked of those; otherwise on the best ranked candidate. A group placed on a frame that backs a snapshot
//!   joins that snapshot (union of objects), so no two snapshots ever share a frame. Kept
//!   snapshots come first, in their previous order, then new ones in the order they were made.
//! - [`cluster_snapshots`] (`incremental = false`) clusters every object from scratch on every
//!   call, one snapshot per placed group on its best ranked frame: two groups can then land on
//!   one frame, and a snapshot can move to another frame from one step to the next.
//!
//! Either way every remembered object detected often enough belongs to exactly one snapshot, and
//! a snapshot's frame saw every one of its objects. Everything is ordered by instance and frame
//! id (no hash order), so the same memory gives the same snapshots. Snapshot images are the frames' images at the VLM
//! resolution ([`downscale_rgb`]), shared, never full frames.
//!
//! Files: `cluster.rs` (the bisection, frame ranking and the from-scratch mode), `memory.rs`
//! (the incremental mode), `image.rs` (downscaling).

mod cluster;
mod image;
mod memory;
#[cfg(test)]
mod tests;

pub use self::cluster::{cluster_snapshots, two_means};
pub use self::image::{downscale_rgb, downscale_rgb_into};
pub use self::memory::SnapshotMemory;

use crate::objects::FrameId;
use ::image::RgbImage;
use scope_core::InstanceId;
use std::sync::Arc;

/// One memory snapshot: a group of objects and the frame that shows them all.
#[derive(Clone, Debug)]
pub struct Snapshot {
    /// The frame.
    pub frame: FrameId,
    /// The objects of the group, sorted.
    pub objects: Vec<InstanceId>,
    /// The frame's image at the VLM resolution, when it was kept.
    pub image: Option<Arc<RgbImage>>,
}
