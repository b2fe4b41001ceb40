//! Mapping and memory (`[map]`): the voxel volume and explored map, and the frontier,
//! detection, snapshot and planning sub-sections.

use super::{ConfigError, check, positive, unit};
use serde::{Deserialize, Serialize};

/// Mapping and memory (crate `scope-map`, METHOD.md §3–§5): the free-space voxel volume, the
/// explored map, occupancy, and the sub-sections for frontiers, detection, snapshots and planning.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapConfig {
    /// Side of one voxel and of one cell of the top-down maps (metres; METHOD.md §3: 0.1).
    pub voxel_m: f32,
    /// Bottom of the voxel volume relative to the floor (metres; −0.2).
    pub min_height_m: f32,
    /// Top of the voxel volume relative to the floor (metres; 3.5).
    pub max_height_m: f32,
    /// A voxel is carved free only when its centre is closer than this to the camera (planar
    /// depth along the camera's −z axis, metres; 3.0).
    pub max_range_m: f32,
    /// A voxel is carved free only when its centre lies more than this many voxels in front of the
    /// observed depth (voxels; 1.0).
    pub carve_margin_voxels: f32,
    /// Free voxels carved within this horizontal distance of the camera mark their cell explored
    /// (metres; 1.7).
    pub explored_radius_m: f32,
    /// After each move, navigable cells within this distance of the agent are marked explored
    /// (metres; 0.7).
    pub move_explored_radius_m: f32,
    /// Radius of the start disc that is free and explored before the first frame (metres; 0.6).
    pub start_disc_radius_m: f32,
    /// Height above the floor of the slice that must be free for a cell to be navigable
    /// (metres; ~0.2).
    pub occupancy_height_m: f32,
    /// Height above the floor of the floor slice, which must NOT be free for a cell to be
    /// navigable (metres; −0.1, the voxel just below the floor surface).
    pub floor_slice_height_m: f32,
    /// Side of the square map allocated around the start (metres); the map grows by itself when a
    /// frame reaches beyond it.
    pub initial_extent_m: f32,
    /// Extra room added on each side when the map grows (metres).
    pub grow_margin_m: f32,
    /// Largest side the map may grow to (metres); a frame that would need more is an error.
    pub max_extent_m: f32,
    /// Frontiers (METHOD.md §4).
    pub frontier: FrontierConfig,
    /// Object detection from the instance channel (METHOD.md §5).
    pub detection: DetectionConfig,
    /// Memory snapshots (METHOD.md §5).
    pub snapshot: SnapshotConfig,
    /// Path planning on the agent's own map (issue 3 §5).
    pub planning: PlanningConfig,
}

impl Default for MapConfig {
    fn default() -> Self {
        Self {
            voxel_m: 0.1,
            min_height_m: -0.2,
            max_height_m: 3.5,
            max_range_m: 3.0,
            carve_margin_voxels: 1.0,
            explored_radius_m: 1.7,
            move_explored_radius_m: 0.7,
            start_disc_radius_m: 0.6,
            occupancy_height_m: 0.2,
            floor_slice_height_m: -0.1,
            initial_extent_m: 24.0,
            grow_margin_m: 6.0,
            max_extent_m: 200.0,
            frontier: FrontierConfig::default(),
            detection: DetectionConfig::default(),
            snapshot: SnapshotConfig::default(),
            planning: PlanningConfig::default(),
        }
    }
}

/// Frontier extraction, clustering, tracking and navigation points (METHOD.md §4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrontierConfig {
    /// A navigable island cell is a frontier cell when at least this many of its 8 neighbours are
    /// unexplored (cells; 8 = all of them).
    pub unexplored_neighbours: u32,
    /// Clusters (4-connected) with fewer cells are dropped (cells; 20).
    pub min_cells: u32,
    /// A cluster spanning more than this angle around the agent is split into
    /// ⌊span / max_span⌋ + 1 angular parts (degrees; 150).
    pub max_span_deg: f32,
    /// A new region with IoU above this to an old frontier is the same frontier (0.95).
    pub same_iou: f32,
    /// ... or when the two differ by at most this many cells (cells; 3).
    pub same_max_diff_cells: u32,
    /// Splits and merges keep the old frontiers when the IoUs sum above this (0.95).
    pub split_merge_iou_sum: f32,
    /// Edge cells (navigation point candidates) have at least this many unexplored neighbours (4).
    pub edge_min_unexplored: u32,
    /// ... and at most this many (6).
    pub edge_max_unexplored: u32,
    /// Edge cells farther than this from the frontier region are not candidates (metres).
    pub nav_point_search_m: f32,
    /// Candidates whose alignment (cosine to the frontier direction) is within this of the best
    /// are equally aligned; the nearest to the agent among them wins (dimensionless).
    pub nav_point_alignment_tolerance: f32,
    /// The navigation point is pushed to a cell at least this far from any obstacle cell (metres).
    pub nav_point_clearance_m: f32,
    /// Size of the frontier snapshot image requested from the world (pixels, square; 360).
    pub snapshot_size_px: u32,
}

impl Default for FrontierConfig {
    fn default() -> Self {
        Self {
            unexplored_neighbours: 8,
            min_cells: 20,
            max_span_deg: 150.0,
            same_iou: 0.95,
            same_max_diff_cells: 3,
            split_merge_iou_sum: 0.95,
            edge_min_unexplored: 4,
            edge_max_unexplored: 6,
            nav_point_search_m: 1.0,
            nav_point_alignment_tolerance: 0.05,
            nav_point_clearance_m: 0.3,
            snapshot_size_px: 360,
        }
    }
}

/// Object detection from the renderer's instance channel through a noise model (METHOD.md §5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectionConfig {
    /// Seed of the detection noise (the episode seed is mixed in by the caller).
    pub seed: u64,
    /// Masks covering less than this fraction of the image are never detected (fraction of the
    /// pixels; resolution independent).
    pub min_mask_fraction: f32,
    /// Miss probability of a mask at the minimum size (probability).
    pub miss_prob_at_min: f32,
    /// The miss probability falls as exp(−(a − a_min) / scale) with the mask's image fraction a
    /// (fraction of the pixels).
    pub miss_area_scale: f32,
    /// Probability that a detection is labelled with another category of its similarity group.
    pub confusion_prob: f32,
    /// Groups of categories that are confused with one another (priors' vocabulary).
    pub similar_categories: Vec<Vec<String>>,
    /// Categories never detected (structure and floor coverings).
    pub background_classes: Vec<String>,
    /// Detections whose back-projected centre is farther than this are dropped (metres; 3.5),
    /// measured as `distance_from` says.
    pub max_distance_m: f32,
    /// How `max_distance_m` is measured: from the `"camera"` in 3D (default) or top-down from
    /// the agent, `"agent-xz"` (the reference code, `filter_gobs_with_distance`; set in
    /// `config/reference.toml`).
    pub distance_from: DistanceFrom,
    /// Most mask pixels back-projected per detection (pixels; an even pixel stride is used).
    pub max_points_per_detection: u32,
    /// Merged object points are kept on a grid of this side (metres).
    pub point_grid_m: f32,
    /// Object pruning (the reference code's `periodic_cleanup_objects` → `filter_objects`):
    /// after every frame whose running index `i` (0-based, in the episode) has
    /// `(i + 1) % cleanup_every_frames == 0`, objects whose top-down centre lies farther than
    /// `cleanup_distance_m` from the agent and that were detected in fewer than
    /// `cleanup_min_detections` frames or hold fewer than `cleanup_min_points` merged points are
    /// forgotten (frames, snapshots). 0 (default) never prunes; `config/reference.toml` sets
    /// the reference's 12 (`filter_interval`).
    pub cleanup_every_frames: u32,
    /// Only objects whose top-down centre lies farther than this from the agent are pruned
    /// (metres, habitat x–z; the reference's `obj_include_dist`, 3.5).
    pub cleanup_distance_m: f32,
    /// Far objects detected in fewer frames than this are pruned (frames; the reference's
    /// `obj_min_detections`, 2).
    pub cleanup_min_detections: u32,
    /// Far objects with fewer merged points (cells of `point_grid_m`) than this are pruned
    /// (points; the reference's `obj_min_points`, 0 = no point criterion).
    pub cleanup_min_points: u32,
}

/// How a detection's distance is measured for `map.detection.max_distance_m` (METHOD.md §5).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DistanceFrom {
    /// The 3D distance from the camera to the detection's centre (ours; default).
    Camera,
    /// The top-down (x–z) distance from the agent, whose x–z are the camera's (the reference
    /// code, `filter_gobs_with_distance` in `src/scene_goatbench.py` / `scene_aeqa.py`).
    #[serde(alias = "agent_xz")]
    AgentXz,
}

impl Default for DetectionConfig {
    fn default() -> Self {
        let groups: &[&[&str]] = &[
            &["chair", "armchair", "office_chair"],
            &["table", "dining_table", "coffee_table", "desk"],
            &["cabinet", "dresser", "nightstand", "wardrobe"],
            &["tv", "monitor"],
            &["oven", "microwave", "dishwasher"],
            &["washing_machine", "clothes_dryer"],
            &["kitchen_counter", "kitchen_island"],
            &["plant", "vase"],
            &["picture", "mirror"],
            &["bathtub", "shower"],
        ];
        Self {
            seed: 0,
            min_mask_fraction: 0.0005,
            miss_prob_at_min: 0.5,
            miss_area_scale: 0.005,
            confusion_prob: 0.05,
            similar_categories: groups
                .iter()
                .map(|g| g.iter().map(|s| (*s).to_owned()).collect())
                .collect(),
            background_classes: ["wall", "floor", "ceiling", "door", "rug", "carpet"]
                .iter()
                .map(|s| (*s).to_owned())
                .collect(),
            max_distance_m: 3.5,
            distance_from: DistanceFrom::Camera,
            max_points_per_detection: 512,
            point_grid_m: 0.05,
            cleanup_every_frames: 0,
            cleanup_distance_m: 3.5,
            cleanup_min_detections: 2,
            cleanup_min_points: 0,
        }
    }
}

/// The confidence that breaks a tie between candidate frames with as many detections
/// (`map.snapshot.frame_confidence`, METHOD.md §5).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FrameConfidence {
    /// The summed confidence of every detection of the frame (ours; default).
    All,
    /// The summed confidence of the group's objects in the frame only (the reference code,
    /// `SceneHierarchicalClustering.select_frame`).
    Group,
}

/// Memory snapshots: bisecting 2-means over object centres (METHOD.md §5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SnapshotConfig {
    /// Snapshot images are kept at this square size (pixels; the VLM resolution, 360).
    pub image_size: u32,
    /// Lloyd iterations of each 2-means split.
    pub kmeans_iterations: u32,
    /// Snapshots persist across the steps of an episode (as 3D-Mem's clustering): objects stay
    /// on their snapshot's frame, only objects without one are clustered, a group prefers a frame
    /// that already backs a snapshot and joins that snapshot, so no two snapshots share a frame.
    /// `false`: every step clusters all objects from scratch (two groups may then land on one
    /// frame, and snapshots may move between frames from step to step).
    pub incremental: bool,
    /// With `incremental`: on every update, a snapshot holding an object whose top-down centre
    /// lies within `touched_radius_m` of the agent is dissolved, and its objects are clustered
    /// again with the objects in no snapshot (3D-Mem's `update_snapshots`: the objects new this
    /// step and those near the agent). `false` (default): a snapshot stays while its frame saw all
    /// of its objects. `config/reference.toml` sets the reference code's `true`.
    pub recluster_touched: bool,
    /// The radius of `recluster_touched` (metres, top-down; the reference's
    /// `obj_include_dist + 0.5` = 3.5 + 0.5). Read only with `recluster_touched`.
    pub touched_radius_m: f32,
    /// Objects detected in fewer frames than this are in no snapshot until they are (at least 1;
    /// 1, the default, keeps every object). The reference code's `min_detection` is 1 in its
    /// evaluation configs (`cfg/eval_goatbench.yaml`, `cfg/eval_aeqa.yaml`), so
    /// `config/reference.toml` states 1 as well.
    pub min_detections: u32,
    /// With `incremental`: a group prefers a frame that backs a snapshot kept from an earlier
    /// update as well as one made earlier in this update (default `true`). `false` (the
    /// reference code's `SceneHierarchicalClustering.select_frame`, set in
    /// `config/reference.toml`): only frames picked earlier in this update are preferred. Either
    /// way a group placed on a kept snapshot's frame joins that snapshot.
    pub prefer_kept_frames: bool,
    /// Among candidate frames with as many detections, the higher summed confidence wins: of
    /// `"all"` of the frame's detections (default) or of the `"group"`'s objects only (the
    /// reference code, set in `config/reference.toml`).
    pub frame_confidence: FrameConfidence,
    /// Every object shown in a decision prompt comes with its crop (METHOD.md §8, §14): the
    /// object's mask bounding box in its snapshot's frame, padded, cut from that frame's image
    /// at the VLM resolution. `false`: class names only.
    pub object_crops: bool,
    /// Padding around a crop's mask box, as a fraction of the box's longer side (≥ 0).
    pub crop_padding: f32,
    /// Smallest crop side (pixels of the VLM-resolution frame image; smaller boxes grow about
    /// their centre).
    pub crop_min_px: u32,
}

impl Default for SnapshotConfig {
    fn default() -> Self {
        Self {
            image_size: 360,
            kmeans_iterations: 10,
            incremental: true,
            recluster_touched: false,
            touched_radius_m: 4.0,
            min_detections: 1,
            prefer_kept_frames: true,
            frame_confidence: FrameConfidence::All,
            object_crops: true,
            crop_padding: 0.15,
            crop_min_px: 32,
        }
    }
}

/// Path planning on the agent's own map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlanningConfig {
    /// Cells whose centre is within this distance of an obstacle cell's centre are blocked
    /// (metres; about the agent radius plus half a cell).
    pub inflation_m: f32,
    /// Observe points for a chosen object lie at this distance from it (metres; GOAT 1.5).
    pub observe_distance_m: f32,
    /// The same for A-EQA (metres; 0.75).
    pub observe_distance_aeqa_m: f32,
    /// A start or goal inside an inflated cell is moved to the nearest free cell within this
    /// distance (metres).
    pub snap_radius_m: f32,
}

impl Default for PlanningConfig {
    fn default() -> Self {
        Self {
            inflation_m: 0.2,
            observe_distance_m: 1.5,
            observe_distance_aeqa_m: 0.75,
            snap_radius_m: 1.0,
        }
    }
}

impl MapConfig {
    /// Checks the ranges of every `map.*` key.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the first offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        positive("map.voxel_m", self.voxel_m)?;
        check(
            "map.max_height_m",
            self.max_height_m,
            self.max_height_m > self.min_height_m + self.voxel_m,
            "must exceed map.min_height_m by more than one voxel",
        )?;
        let layers = ((self.max_height_m - self.min_height_m) / self.voxel_m).round();
        check(
            "map.max_height_m",
            self.max_height_m,
            layers <= 63.0,
            "the volume may hold at most 63 voxels per column (scope-map stores a column in one word)",
        )?;
        check(
            "map.occupancy_height_m",
            self.occupancy_height_m,
            self.occupancy_height_m >= self.min_height_m
                && self.occupancy_height_m < self.max_height_m,
            "must lie in [map.min_height_m, map.max_height_m)",
        )?;
        check(
            "map.floor_slice_height_m",
            self.floor_slice_height_m,
            self.floor_slice_height_m >= self.min_height_m
                && self.floor_slice_height_m < self.occupancy_height_m,
            "must lie in [map.min_height_m, map.occupancy_height_m)",
        )?;
        positive("map.max_range_m", self.max_range_m)?;
        check(
            "map.carve_margin_voxels",
            self.carve_margin_voxels,
            self.carve_margin_voxels >= 0.0,
            "must be >= 0",
        )?;
        positive("map.explored_radius_m", self.explored_radius_m)?;
        check(
            "map.move_explored_radius_m",
            self.move_explored_radius_m,
            self.move_explored_radius_m >= 0.0,
            "must be >= 0",
        )?;
        check(
            "map.start_disc_radius_m",
            self.start_disc_radius_m,
            self.start_disc_radius_m >= 0.0,
            "must be >= 0",
        )?;
        positive("map.initial_extent_m", self.initial_extent_m)?;
        check(
            "map.max_extent_m",
            self.max_extent_m,
            self.max_extent_m >= self.initial_extent_m,
            "must be >= map.initial_extent_m",
        )?;
        check(
            "map.grow_margin_m",
            self.grow_margin_m,
            self.grow_margin_m >= self.max_range_m,
            "must be >= map.max_range_m",
        )?;
        let f = &self.frontier;
        check(
            "map.frontier.unexplored_neighbours",
            f.unexplored_neighbours,
            (1..=8).contains(&f.unexplored_neighbours),
            "must be in [1, 8]",
        )?;
        check(
            "map.frontier.max_span_deg",
            f.max_span_deg,
            f.max_span_deg > 0.0 && f.max_span_deg <= 360.0,
            "must be in (0, 360]",
        )?;
        unit("map.frontier.same_iou", f.same_iou)?;
        check(
            "map.frontier.split_merge_iou_sum",
            f.split_merge_iou_sum,
            f.split_merge_iou_sum > 0.0,
            "must be > 0",
        )?;
        check(
            "map.frontier.edge_max_unexplored",
            f.edge_max_unexplored,
            f.edge_max_unexplored >= f.edge_min_unexplored && f.edge_max_unexplored <= 8,
            "must be in [map.frontier.edge_min_unexplored, 8]",
        )?;
        check(
            "map.frontier.nav_point_search_m",
            f.nav_point_search_m,
            f.nav_point_search_m >= 0.0,
            "must be >= 0",
        )?;
        check(
            "map.frontier.nav_point_clearance_m",
            f.nav_point_clearance_m,
            f.nav_point_clearance_m >= 0.0,
            "must be >= 0",
        )?;
        check(
            "map.frontier.snapshot_size_px",
            f.snapshot_size_px,
            f.snapshot_size_px >= 16,
            "must be at least 16",
        )?;
        let d = &self.detection;
        unit("map.detection.min_mask_fraction", d.min_mask_fraction)?;
        unit("map.detection.miss_prob_at_min", d.miss_prob_at_min)?;
        positive("map.detection.miss_area_scale", d.miss_area_scale)?;
        unit("map.detection.confusion_prob", d.confusion_prob)?;
        positive("map.detection.max_distance_m", d.max_distance_m)?;
        check(
            "map.detection.max_points_per_detection",
            d.max_points_per_detection,
            d.max_points_per_detection >= 1,
            "must be at least 1",
        )?;
        positive("map.detection.point_grid_m", d.point_grid_m)?;
        check(
            "map.detection.cleanup_distance_m",
            d.cleanup_distance_m,
            d.cleanup_distance_m.is_finite() && d.cleanup_distance_m >= 0.0,
            "must be a finite number >= 0",
        )?;
        check(
            "map.detection.cleanup_min_detections",
            d.cleanup_min_detections,
            d.cleanup_min_detections >= 1,
            "must be at least 1 (1 prunes no object by detections)",
        )?;
        let s = &self.snapshot;
        check(
            "map.snapshot.image_size",
            s.image_size,
            s.image_size >= 16,
            "must be at least 16",
        )?;
        check(
            "map.snapshot.kmeans_iterations",
            s.kmeans_iterations,
            s.kmeans_iterations >= 1,
            "must be at least 1",
        )?;
        check(
            "map.snapshot.touched_radius_m",
            s.touched_radius_m,
            s.touched_radius_m.is_finite() && s.touched_radius_m >= 0.0,
            "must be a finite number >= 0",
        )?;
        check(
            "map.snapshot.min_detections",
            s.min_detections,
            s.min_detections >= 1,
            "must be at least 1 (1 keeps every object)",
        )?;
        check(
            "map.snapshot.crop_padding",
            s.crop_padding,
            s.crop_padding.is_finite() && (0.0..=2.0).contains(&s.crop_padding),
            "must be in [0, 2]",
        )?;
        check(
            "map.snapshot.crop_min_px",
            s.crop_min_px,
            (1..=s.image_size).contains(&s.crop_min_px),
            "must be in 1..=map.snapshot.image_size",
        )?;
        let p = &self.planning;
        check(
            "map.planning.inflation_m",
            p.inflation_m,
            p.inflation_m >= 0.0,
            "must be >= 0",
        )?;
        positive("map.planning.observe_distance_m", p.observe_distance_m)?;
        positive(
            "map.planning.observe_distance_aeqa_m",
            p.observe_distance_aeqa_m,
        )?;
        check(
            "map.planning.snap_radius_m",
            p.snap_radius_m,
            p.snap_radius_m >= 0.0,
            "must be >= 0",
        )?;
        Ok(())
    }
}
