//! The object memory: one memory object per instance, with merged points, class votes and the
//! frames that saw it (METHOD.md §5).
//!
//! With `map.detection.cleanup_every_frames` (the reference code's `periodic_cleanup_objects`
//! → `filter_objects`), [`ObjectMemory::periodic_cleanup`] prunes, after every N-th frame, the
//! objects far from the agent that were detected too rarely or hold too few points: they leave
//! the memory and the detection lists of their frames (a frame left with no detection drops its
//! image), so no frame refers to them; the caller drops them from its snapshots
//! ([`crate::SnapshotMemory::forget`]). An instance detected again later is a new object.
//!
//! Each observed frame becomes a [`FrameRecord`]: its pose, its detections (instance and
//! confidence) and, when it detected anything, its image downscaled to the VLM resolution (360²)
//! — never the full-resolution frame. Detections merge into [`MemoryObject`]s keyed by instance:
//! points are kept on a grid of `point_grid_m` (so an object seen many times does not grow
//! without bound), each detection adds its confidence as a vote for its label, and the frame id
//! is recorded.

use crate::detection::Detection;
use image::RgbImage;
use scope_core::config::DetectionConfig;
use scope_core::{InstanceId, Point3, Pose};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashSet};
use std::sync::Arc;

/// The id of an observed frame, in observation order within an episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(transparent)]
pub struct FrameId(pub u32);

/// One observed frame, as the memory keeps it.
#[derive(Clone, Debug)]
pub struct FrameRecord {
    /// Its id.
    pub id: FrameId,
    /// The episode step it was observed at.
    pub step: u32,
    /// The camera pose `world_from_camera`.
    pub world_from_camera: Pose,
    /// Instances detected in it, with their confidence, sorted by instance.
    pub detections: Vec<(InstanceId, f32)>,
    /// The frame's image at the VLM resolution (only for frames that detected something).
    pub image: Option<Arc<RgbImage>>,
}

impl FrameRecord {
    /// Sum of the detection confidences.
    pub fn confidence_sum(&self) -> f32 {
        self.detections.iter().map(|d| d.1).sum()
    }

    /// Sum of the confidences of the frame's detections of `ids` (instances it did not detect
    /// add nothing; list each instance once).
    pub fn confidence_sum_of(&self, ids: &[InstanceId]) -> f32 {
        ids.iter()
            .filter_map(|id| {
                self.detections
                    .binary_search_by_key(id, |d| d.0)
                    .ok()
                    .map(|i| self.detections[i].1)
            })
            .sum()
    }

    /// Whether the frame detected `id`.
    pub fn saw(&self, id: InstanceId) -> bool {
        self.detections.binary_search_by_key(&id, |d| d.0).is_ok()
    }
}

/// One remembered object.
#[derive(Clone, Debug)]
pub struct MemoryObject {
    /// The instance it stands for.
    pub instance: InstanceId,
    /// Merged points on the point grid (grid indices; see [`MemoryObject::points`]).
    cells: HashSet<[i32; 3]>,
    grid_m: f32,
    /// Summed confidence per detected label.
    pub class_votes: BTreeMap<String, f32>,
    /// Frames that detected it, in order.
    pub frames: Vec<FrameId>,
    /// Highest confidence of any detection.
    pub best_confidence: f32,
}

impl MemoryObject {
    /// The label with the most votes (ties: alphabetical first).
    pub fn class(&self) -> &str {
        self.class_votes
            .iter()
            .fold(None::<(&String, f32)>, |best, (k, v)| match best {
                Some((_, bv)) if bv >= *v => best,
                _ => Some((k, *v)),
            })
            .map(|(k, _)| k.as_str())
            .unwrap_or("")
    }

    /// The merged points (habitat frame, metres; centres of the point grid cells).
    pub fn points(&self) -> Vec<Point3> {
        let g = self.grid_m;
        let mut v: Vec<[i32; 3]> = self.cells.iter().copied().collect();
        v.sort_unstable();
        v.iter()
            .map(|c| {
                Point3::new(
                    (c[0] as f32 + 0.5) * g,
                    (c[1] as f32 + 0.5) * g,
                    (c[2] as f32 + 0.5) * g,
                )
            })
            .collect()
    }

    /// Number of merged points.
    pub fn point_count(&self) -> usize {
        self.cells.len()
    }

    /// The centre of the merged points (habitat frame, metres).
    pub fn center(&self) -> Point3 {
        let n = self.cells.len().max(1) as f32;
        let g = self.grid_m;
        let s = self.cells.iter().fold([0f64; 3], |a, c| {
            [a[0] + c[0] as f64, a[1] + c[1] as f64, a[2] + c[2] as f64]
        });
        Point3::new(
            (s[0] as f32 / n + 0.5) * g,
            (s[1] as f32 / n + 0.5) * g,
            (s[2] as f32 / n + 0.5) * g,
        )
    }
}

/// All remembered objects and observed frames of an episode.
#[derive(Clone, Debug)]
pub struct ObjectMemory {
    grid_m: f32,
    objects: BTreeMap<InstanceId, MemoryObject>,
    frames: Vec<FrameRecord>,
}

impl ObjectMemory {
    /// An empty memory keeping points on a grid of `point_grid_m` metres.
    pub fn new(point_grid_m: f32) -> Self {
        Self {
            grid_m: point_grid_m,
            objects: BTreeMap::new(),
            frames: Vec::new(),
        }
    }

    /// Records a frame observed at `step` from `world_from_camera` with its detections; `image`
    /// (already at the VLM resolution) is kept only when there is at least one detection.
    /// Returns the frame's id.
    pub fn add_frame(
        &mut self,
        step: u32,
        world_from_camera: Pose,
        detections: &[Detection],
        image: Option<RgbImage>,
    ) -> FrameId {
        let id = FrameId(self.frames.len() as u32);
        let g = self.grid_m;
        for d in detections {
            let obj = self
                .objects
                .entry(d.instance)
                .or_insert_with(|| MemoryObject {
                    instance: d.instance,
                    cells: HashSet::new(),
                    grid_m: g,
                    class_votes: BTreeMap::new(),
                    frames: Vec::new(),
                    best_confidence: 0.0,
                });
            for p in &d.points {
                obj.cells.insert([
                    (p.x / g).floor() as i32,
                    (p.y / g).floor() as i32,
                    (p.z / g).floor() as i32,
                ]);
            }
            *obj.class_votes.entry(d.category.clone()).or_insert(0.0) += d.confidence;
            if obj.frames.last() != Some(&id) {
                obj.frames.push(id);
            }
            obj.best_confidence = obj.best_confidence.max(d.confidence);
        }
        let mut dets: Vec<(InstanceId, f32)> = detections
            .iter()
            .map(|d| (d.instance, d.confidence))
            .collect();
        dets.sort_by_key(|d| d.0);
        dets.dedup_by_key(|d| d.0);
        let image = if dets.is_empty() {
            None
        } else {
            image.map(Arc::new)
        };
        self.frames.push(FrameRecord {
            id,
            step,
            world_from_camera,
            detections: dets,
            image,
        });
        id
    }

    /// The remembered objects, by instance.
    pub fn objects(&self) -> &BTreeMap<InstanceId, MemoryObject> {
        &self.objects
    }

    /// The observed frames, by id.
    pub fn frames(&self) -> &[FrameRecord] {
        &self.frames
    }

    /// The frame with this id.
    pub fn frame(&self, id: FrameId) -> Option<&FrameRecord> {
        self.frames.get(id.0 as usize)
    }

    /// Whether the pruning runs after `frame` (`map.detection.cleanup_every_frames` = N > 0 and
    /// `(frame + 1) % N == 0`: after the N-th, 2N-th, ... frame of the episode). The reference
    /// code's `processing_needed(filter_interval, ...)` counts `cnt_step · total_views + view`
    /// instead (`docs/fidelity.md`, §5 object pruning).
    pub fn cleanup_due(frame: FrameId, cfg: &DetectionConfig) -> bool {
        cfg.cleanup_every_frames > 0
            && (u64::from(frame.0) + 1).is_multiple_of(u64::from(cfg.cleanup_every_frames))
    }

    /// Runs [`ObjectMemory::prune`] when [`ObjectMemory::cleanup_due`] says so after `frame`;
    /// returns the pruned instances (sorted; empty when it did not run).
    pub fn periodic_cleanup(
        &mut self,
        frame: FrameId,
        agent: Point3,
        cfg: &DetectionConfig,
    ) -> Vec<InstanceId> {
        if Self::cleanup_due(frame, cfg) {
            self.prune(agent, cfg)
        } else {
            Vec::new()
        }
    }

    /// Forgets every object whose top-down centre lies farther than `cfg.cleanup_distance_m`
    /// from `agent` (habitat frame, metres; x–z only) and that was detected in fewer than
    /// `cfg.cleanup_min_detections` frames or holds fewer than `cfg.cleanup_min_points` merged
    /// points (3D-Mem's `filter_objects`); objects at or within that distance stay whatever
    /// their counts. A pruned object leaves the detection lists of its frames; a frame left
    /// without detections drops its image. Returns the pruned instances, sorted.
    pub fn prune(&mut self, agent: Point3, cfg: &DetectionConfig) -> Vec<InstanceId> {
        let far2 = cfg.cleanup_distance_m * cfg.cleanup_distance_m;
        let pruned: Vec<InstanceId> = self
            .objects
            .values()
            .filter(|o| {
                let c = o.center();
                let d2 = (c.x - agent.x).powi(2) + (c.z - agent.z).powi(2);
                d2 > far2
                    && (o.frames.len() < cfg.cleanup_min_detections as usize
                        || o.point_count() < cfg.cleanup_min_points as usize)
            })
            .map(|o| o.instance)
            .collect();
        for id in &pruned {
            let Some(obj) = self.objects.remove(id) else {
                continue;
            };
            for f in obj.frames {
                if let Some(rec) = self.frames.get_mut(f.0 as usize) {
                    rec.detections.retain(|d| d.0 != *id);
                    if rec.detections.is_empty() {
                        rec.image = None;
                    }
                }
            }
        }
        if !pruned.is_empty() {
            tracing::debug!(
                pruned = pruned.len(),
                objects = self.objects.len(),
                "objects pruned"
            );
        }
        pruned
    }

    /// Bytes held by frame images (for memory reports).
    pub fn image_bytes(&self) -> usize {
        self.frames
            .iter()
            .filter_map(|f| f.image.as_ref())
            .map(|i| i.as_raw().len())
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn det(id: u32, cat: &str, conf: f32, at: [f32; 3]) -> Detection {
        let c = Point3::new(at[0], at[1], at[2]);
        Detection {
            instance: InstanceId(id),
            category: cat.to_owned(),
            confidence: conf,
            pixels: 100,
            bbox_px: [0, 0, 9, 9],
            points: vec![
                c,
                c + scope_core::Vec3::new(0.01, 0.0, 0.0),
                c + scope_core::Vec3::new(0.2, 0.0, 0.0),
            ],
            center: c,
            distance_m: 1.0,
        }
    }

    /// Issue 14: `cleanup_every_frames` (3D-Mem's `periodic_cleanup_objects` → `filter_objects`,
    /// every 12 frames). After the 12th frame, far objects detected once (1) or with too few
    /// points (4: one point, fewer than 2) are pruned and leave their frames; far objects seen twice (2) and near ones (3)
    /// stay. By default (0) nothing is ever pruned.
    #[test]
    fn far_objects_seen_too_rarely_are_pruned_every_nth_frame() {
        let pose = Pose::identity();
        let reference = DetectionConfig {
            cleanup_every_frames: 12,
            cleanup_min_points: 2,
            ..DetectionConfig::default()
        };
        let mut m = ObjectMemory::new(0.05);
        let far = [10.0, 0.5, 0.0];
        let mut tiny = det(4, "cup", 0.9, [0.0, 0.5, 10.0]);
        tiny.points.truncate(1);
        let f0 = m.add_frame(
            0,
            pose,
            &[
                det(1, "lamp", 0.9, far),
                det(2, "sofa", 0.9, [0.0, 0.5, -10.0]),
            ],
            Some(RgbImage::new(4, 4)),
        );
        m.add_frame(
            0,
            pose,
            &[det(1, "lamp", 0.9, far)],
            Some(RgbImage::new(4, 4)),
        );
        let mut m1 = ObjectMemory::new(0.05);
        let g0 = m1.add_frame(
            0,
            pose,
            &[det(1, "lamp", 0.9, far)],
            Some(RgbImage::new(4, 4)),
        );
        let g1 = m1.add_frame(
            0,
            pose,
            &[det(2, "sofa", 0.9, [0.0, 0.5, -10.0]), tiny],
            Some(RgbImage::new(4, 4)),
        );
        m1.add_frame(1, pose, &[det(2, "sofa", 0.9, [0.0, 0.5, -10.0])], None);
        m1.add_frame(1, pose, &[det(3, "bed", 0.9, [1.0, 0.5, 1.0])], None);
        let agent = Point3::new(0.0, 0.0, 0.0);
        let mut due = Vec::new();
        for i in 4..12u32 {
            let f = m1.add_frame(2, pose, &[], None);
            assert_eq!(f, FrameId(i));
            let pruned = m1.periodic_cleanup(f, agent, &DetectionConfig::default());
            assert!(pruned.is_empty(), "off by default");
            let pruned = m1.periodic_cleanup(f, agent, &reference);
            if !pruned.is_empty() {
                due.push((f, pruned));
            }
        }
        assert_eq!(due, vec![(FrameId(11), vec![InstanceId(1), InstanceId(4)])]);
        assert_eq!(
            m1.objects().keys().copied().collect::<Vec<_>>(),
            vec![InstanceId(2), InstanceId(3)]
        );
        let g0 = m1.frame(g0).unwrap();
        assert!(g0.detections.is_empty() && g0.image.is_none(), "{g0:?}");
        let g1 = m1.frame(g1).unwrap();
        assert!(!g1.saw(InstanceId(4)) && g1.saw(InstanceId(2)) && g1.image.is_some());
        assert!(
            m1.frames()
                .iter()
                .all(|f| f.detections.iter().all(|d| m1.objects().contains_key(&d.0)))
        );
        // Seen again, 1 is a new object of its new frames only.
        let f = m1.add_frame(3, pose, &[det(1, "lamp", 0.9, far)], None);
        assert_eq!(m1.objects()[&InstanceId(1)].frames, vec![f]);
        // The schedule: after the 12th, 24th, ... frame only; never with 0.
        assert!(!ObjectMemory::cleanup_due(FrameId(10), &reference));
        assert!(ObjectMemory::cleanup_due(FrameId(23), &reference));
        assert!(!ObjectMemory::cleanup_due(
            FrameId(11),
            &DetectionConfig::default()
        ));
        // Standing by 1 (seen twice anyway), the far 2 (seen once) goes and leaves f0.
        let here = Point3::new(10.0, 0.0, 0.0);
        assert_eq!(m.prune(here, &reference), vec![InstanceId(2)]);
        assert_eq!(m.frame(f0).unwrap().detections.len(), 1);
    }

    #[test]
    fn detections_merge_into_one_object_per_instance() {
        let mut m = ObjectMemory::new(0.05);
        let pose = Pose::identity();
        let f0 = m.add_frame(0, pose, &[det(3, "chair", 0.9, [1.0, 0.5, 1.0])], None);
        let f1 = m.add_frame(
            1,
            pose,
            &[
                det(3, "armchair", 0.4, [1.0, 0.5, 1.0]),
                det(4, "sofa", 0.8, [3.0, 0.5, 1.0]),
            ],
            Some(RgbImage::new(4, 4)),
        );
        let f2 = m.add_frame(2, pose, &[], Some(RgbImage::new(4, 4)));
        assert_eq!(m.objects().len(), 2);
        let chair = &m.objects()[&InstanceId(3)];
        assert_eq!(chair.class(), "chair");
        assert_eq!(chair.frames, vec![f0, f1]);
        // The two close points share a grid cell; the repeated detection adds nothing new.
        assert_eq!(chair.point_count(), 2);
        assert!((chair.center().x - 1.1).abs() < 0.06);
        assert!(m.frame(f1).unwrap().image.is_some());
        assert!(
            m.frame(f2).unwrap().image.is_none(),
            "frames without detections keep no image"
        );
        assert!(m.frame(f1).unwrap().saw(InstanceId(4)));
        assert!((m.frame(f1).unwrap().confidence_sum() - 1.2).abs() < 1e-6);
        let f1 = m.frame(f1).unwrap();
        assert!((f1.confidence_sum_of(&[InstanceId(4)]) - f1.detections[1].1).abs() < 1e-6);
        assert_eq!(f1.confidence_sum_of(&[InstanceId(99)]), 0.0);
    }
}
