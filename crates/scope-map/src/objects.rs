//! The object memory: one memory object per instance, with merged points, class votes and the
//! frames that saw it (METHOD.md §5).
//!
//! Each observed frame becomes a [`FrameRecord`]: its pose, its detections (instance and
//! confidence) and, when it detected anything, its image downscaled to the VLM resolution (360²)
//! — never the full-resolution frame. Detections merge into [`MemoryObject`]s keyed by instance:
//! points are kept on a grid of `point_grid_m` (so an object seen many times does not grow
//! without bound), each detection adds its confidence as a vote for its label, and the frame id
//! is recorded.

use crate::detection::Detection;
use image::RgbImage;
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
