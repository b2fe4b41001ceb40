//! # scope-map
//!
//! Mapping and memory for SCOPE-rs (METHOD.md §3–§5): what the agent knows about the house,
//! built only from its own observations.
//!
//! - [`volume`]: the free-space voxel volume (0.1 m, floor −0.2 m to floor +3.5 m), explored
//!   marking, the occupancy slice and the agent's island. Integration tests the voxels of the
//!   frustum's floor footprint within range, so it costs O(range³), never O(house) or O(pixels).
//! - [`frontier`]: frontier cells, 4-connected clusters, angular splits, tracking with stable ids,
//!   navigation points and snapshot requests for new frontiers.
//! - [`planning`]: shortest paths on the agent's own occupancy (obstacles inflated), one
//!   navigation step of at most `agent.max_hop_m`, observe points for a chosen object.
//! - [`detection`]: detections from the renderer's instance channel through a configurable noise
//!   model, back-projected to 3D.
//! - [`objects`]: object memory (one object per instance: merged points, class votes, frames).
//! - [`snapshots`]: memory snapshots by bisecting 2-means, kept from step to step of an episode
//!   ([`SnapshotMemory`]: one snapshot per frame), images kept at the VLM resolution.
//! - [`topdown`]: the top-down map image (occupancy, explored, frontiers with ids, objects,
//!   trajectory, an optional scalar layer).
//!
//! Every component is plain data plus functions that take inputs and return outputs: no threads
//! of its own (rayon is used inside calls), no clock, no I/O; the detection noise takes a seeded
//! RNG from the caller. Frames are borrowed, never kept: the only images the crate stores are
//! downscaled to the VLM resolution.
//!
//! Frames and units: habitat frame (metres, y up); the top-down grid uses global integer cells
//! ([`grid::Cell`]) of `map.voxel_m` in x and z.
#![warn(missing_docs)]

pub mod detection;
pub mod error;
pub mod frontier;
pub mod grid;
pub mod objects;
pub mod planning;
pub mod snapshots;
pub mod topdown;
pub mod volume;

pub use detection::{CategoryLookup, Detection, Detector};
pub use error::MapError;
pub use frontier::{Frontier, FrontierId, FrontierTracker, FrontierUpdate, FrontierViewRequest};
pub use grid::{Cell, GridWindow};
pub use objects::{FrameId, FrameRecord, MemoryObject, ObjectMemory};
pub use planning::{Path, PlanError, PlanningGrid};
pub use snapshots::{
    Snapshot, SnapshotMemory, cluster_snapshots, downscale_rgb, downscale_rgb_into,
};
pub use volume::{FreeSpaceMap, IntegrateStats, OccupancyGrid};
