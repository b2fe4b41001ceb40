//! Object detection from the renderer's instance channel through a noise model (METHOD.md §5).
//!
//! The reference detects with YOLO-World + SAM + CLIP; here the instance channel is the perfect
//! detector and [`Detector`] degrades it by configurable rules, so detection quality is a
//! setting, not a model:
//!
//! - instance 0 (no surface), ids the caller's lookup does not know, and background classes
//!   (`wall`, `floor`, `ceiling`, `door`, `rug`, `carpet`) are skipped;
//! - a mask covering less than `min_mask_fraction` of the image is never detected;
//! - a larger mask is missed with probability `miss_prob_at_min · exp(−(a − a_min) / scale)`
//!   (a = the mask's fraction of the image), so small masks are missed more often;
//! - a detection is labelled with another category of its similarity group with probability
//!   `confusion_prob`;
//! - the detection's confidence is `1 − p_miss(a)` (larger masks are surer);
//! - masks are back-projected to 3D (at most `max_points_per_detection` pixels, on an even pixel
//!   stride), and a detection whose centre is farther than `max_distance_m` (3.5 m) is
//!   dropped: 3D from the camera (`distance_from = "camera"`, the default) or top-down (x–z)
//!   from the agent, whose x–z are the camera's (`"agent-xz"`, the reference code's
//!   `filter_gobs_with_distance`). The top-down distance is never the larger, so `"agent-xz"`
//!   keeps every detection `"camera"` keeps, and also those within reach horizontally that lie
//!   far above or below the camera.
//!
//! Random draws come from the caller's seeded RNG, in increasing instance-id order, so a run is
//! reproducible.

use crate::error::MapError;
use rand::Rng;
use scope_core::config::{DetectionConfig, DistanceFrom};
use scope_core::{InstanceId, PinholeIntrinsics, Point3, Pose};
use std::collections::{BTreeMap, HashMap, HashSet};

/// Maps an instance id to its category name (the priors' vocabulary).
pub trait CategoryLookup {
    /// The category of `id`, `None` when unknown.
    fn category(&self, id: InstanceId) -> Option<&str>;
}

impl CategoryLookup for HashMap<InstanceId, String> {
    fn category(&self, id: InstanceId) -> Option<&str> {
        self.get(&id).map(String::as_str)
    }
}

impl CategoryLookup for BTreeMap<InstanceId, String> {
    fn category(&self, id: InstanceId) -> Option<&str> {
        self.get(&id).map(String::as_str)
    }
}

/// One detected object instance in one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    /// The instance (the association key of the object memory).
    pub instance: InstanceId,
    /// The detected label (possibly confused with a similar category).
    pub category: String,
    /// Confidence in [0, 1].
    pub confidence: f32,
    /// Mask size (pixels).
    pub pixels: u32,
    /// Mask bounding box `[u_min, v_min, u_max, v_max]` (pixels, inclusive).
    pub bbox_px: [u32; 4],
    /// Back-projected mask points (habitat frame, metres), subsampled.
    pub points: Vec<Point3>,
    /// Mean of `points`.
    pub center: Point3,
    /// Distance from the camera to `center` (metres).
    pub distance_m: f32,
}

#[derive(Clone, Copy)]
struct Acc {
    pixels: u32,
    bbox: [u32; 4],
}

/// The detection noise model (see the module doc).
#[derive(Clone, Debug)]
pub struct Detector {
    cfg: DetectionConfig,
    groups: HashMap<String, usize>,
    background: HashSet<String>,
}

impl Detector {
    /// A detector with the settings of `cfg`.
    pub fn new(cfg: &DetectionConfig) -> Self {
        let mut groups = HashMap::new();
        for (i, g) in cfg.similar_categories.iter().enumerate() {
            for c in g {
                groups.entry(c.clone()).or_insert(i);
            }
        }
        Self {
            cfg: cfg.clone(),
            groups,
            background: cfg.background_classes.iter().cloned().collect(),
        }
    }

    /// Miss probability of a mask covering `fraction` of the image (1 below the minimum size).
    pub fn miss_probability(&self, fraction: f32) -> f32 {
        let c = &self.cfg;
        if fraction < c.min_mask_fraction {
            return 1.0;
        }
        (c.miss_prob_at_min * (-(fraction - c.min_mask_fraction) / c.miss_area_scale).exp())
            .clamp(0.0, 1.0)
    }

    /// Whether `category` is a background class (never detected).
    pub fn is_background(&self, category: &str) -> bool {
        self.background.contains(category)
    }

    /// Detects the instances of one frame: `instance` and `depth_m` are the frame's instance ids
    /// and planar depth (row-major, `k`'s size), `world_from_camera` its camera pose. Detections
    /// come sorted by instance id.
    ///
    /// # Errors
    /// [`MapError::BufferSize`] when a buffer does not match `k`.
    pub fn detect<R: Rng + ?Sized>(
        &self,
        instance: &[u32],
        depth_m: &[f32],
        k: &PinholeIntrinsics,
        world_from_camera: &Pose,
        lookup: &dyn CategoryLookup,
        rng: &mut R,
    ) -> Result<Vec<Detection>, MapError> {
        let n = k.pixel_count();
        for (channel, got) in [("instance", instance.len()), ("depth", depth_m.len())] {
            if got != n {
                return Err(MapError::BufferSize {
                    channel,
                    width: k.width,
                    height: k.height,
                    expected: n,
                    got,
                });
            }
        }
        let w = k.width as usize;
        let mut accs: HashMap<u32, Acc> = HashMap::new();
        // One pass, run-length: along a row, neighbouring pixels mostly share an id, so each
        // run of one id costs one map update (no per-pixel index arithmetic).
        for (v, row) in instance.chunks_exact(w.max(1)).enumerate() {
            let mut u = 0;
            while u < row.len() {
                let id = row[u];
                let start = u;
                u += scope_core::runs::run_length(&row[u..]);
                if id == 0 {
                    continue;
                }
                let (u0, u1, v) = (start as u32, (u - 1) as u32, v as u32);
                let e = accs.entry(id).or_insert(Acc {
                    pixels: 0,
                    bbox: [u32::MAX, u32::MAX, 0, 0],
                });
                e.pixels += u1 - u0 + 1;
                e.bbox = [
                    e.bbox[0].min(u0),
                    e.bbox[1].min(v),
                    e.bbox[2].max(u1),
                    e.bbox[3].max(v),
                ];
            }
        }
        let mut ids: Vec<u32> = accs.keys().copied().collect();
        ids.sort_unstable();
        let mut out = Vec::new();
        for id in ids {
            let acc = accs[&id];
            let inst = InstanceId(id);
            let Some(cat) = lookup.category(inst) else {
                continue;
            };
            if self.is_background(cat) {
                continue;
            }
            let fraction = acc.pixels as f32 / n as f32;
            let p_miss = self.miss_probability(fraction);
            if p_miss >= 1.0 || rng.random::<f32>() < p_miss {
                continue;
            }
            let points = self.back_project(instance, depth_m, k, world_from_camera, id, &acc);
            if points.is_empty() {
                continue;
            }
            let center = Point3::from(
                points.iter().map(|p| p.coords).sum::<scope_core::Vec3>() / points.len() as f32,
            );
            let eye = world_from_camera.translation.vector;
            let distance_m = (center.coords - eye).norm();
            let measured_m = match self.cfg.distance_from {
                DistanceFrom::Camera => distance_m,
                DistanceFrom::AgentXz => (center.x - eye.x).hypot(center.z - eye.z),
            };
            if measured_m > self.cfg.max_distance_m {
                continue;
            }
            let category = self.maybe_confuse(cat, rng);
            out.push(Detection {
                instance: inst,
                category,
                confidence: 1.0 - p_miss,
                pixels: acc.pixels,
                bbox_px: acc.bbox,
                points,
                center,
                distance_m,
            });
        }
        Ok(out)
    }

    fn maybe_confuse<R: Rng + ?Sized>(&self, cat: &str, rng: &mut R) -> String {
        let Some(&g) = self.groups.get(cat) else {
            return cat.to_owned();
        };
        let others: Vec<&String> = self.cfg.similar_categories[g]
            .iter()
            .filter(|c| c.as_str() != cat)
            .collect();
        if others.is_empty() || rng.random::<f32>() >= self.cfg.confusion_prob {
            return cat.to_owned();
        }
        others[rng.random_range(0..others.len())].clone()
    }

    fn back_project(
        &self,
        instance: &[u32],
        depth_m: &[f32],
        k: &PinholeIntrinsics,
        pose: &Pose,
        id: u32,
        acc: &Acc,
    ) -> Vec<Point3> {
        let stride = ((acc.pixels as f32 / self.cfg.max_points_per_detection as f32)
            .sqrt()
            .ceil() as u32)
            .max(1);
        let w = k.width as usize;
        let mut out = Vec::new();
        let [u0, v0, u1, v1] = acc.bbox;
        for v in (v0..=v1).step_by(stride as usize) {
            for u in (u0..=u1).step_by(stride as usize) {
                let i = v as usize * w + u as usize;
                let d = depth_m[i];
                if instance[i] == id && d > 0.0 && d.is_finite() {
                    out.push(pose * Point3::from(k.unproject(u, v, d)));
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use scope_core::config::DetectionConfig;
    use scope_core::frame::camera_pose;

    /// A 100 × 100 frame at 90°: background wall (id 1) at 3 m, a chair (id 5) as a square of
    /// `side` pixels at 2 m, a far lamp (id 7) at 4 m.
    fn frame(side: u32) -> (Vec<u32>, Vec<f32>, PinholeIntrinsics) {
        let k = PinholeIntrinsics::from_hfov(100, 100, 90.0).unwrap();
        let mut inst = vec![1u32; 10_000];
        let mut depth = vec![3.0f32; 10_000];
        for v in 0..100u32 {
            for u in 0..100u32 {
                let i = (v * 100 + u) as usize;
                if u >= 40 && u < 40 + side && v >= 40 && v < 40 + side {
                    inst[i] = 5;
                    depth[i] = 2.0;
                } else if u < 10 && v < 10 {
                    inst[i] = 7;
                    depth[i] = 4.0;
                }
            }
        }
        (inst, depth, k)
    }

    fn lookup() -> HashMap<InstanceId, String> {
        HashMap::from([
            (InstanceId(1), "wall".to_owned()),
            (InstanceId(5), "chair".to_owned()),
            (InstanceId(7), "lamp".to_owned()),
        ])
    }

    #[test]
    fn background_far_and_small_are_skipped() {
        let cfg = DetectionConfig {
            miss_prob_at_min: 0.0,
            confusion_prob: 0.0,
            ..DetectionConfig::default()
        };
        let det = Detector::new(&cfg);
        let (inst, depth, k) = frame(20);
        let pose = camera_pose(&Point3::origin(), 0.0, 1.5, 0.0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let d = det
            .detect(&inst, &depth, &k, &pose, &lookup(), &mut rng)
            .unwrap();
        assert_eq!(d.len(), 1, "{d:?}");
        let chair = &d[0];
        assert_eq!(chair.instance, InstanceId(5));
        assert_eq!(chair.category, "chair");
        assert_eq!(chair.pixels, 400);
        assert_eq!(chair.bbox_px, [40, 40, 59, 59]);
        // Square centred at pixel (50, 50) = the image centre, 2 m ahead (−z) at camera height.
        assert!(
            (chair.center - Point3::new(0.0, 1.5, -2.0)).norm() < 0.05,
            "{:?}",
            chair.center
        );
        assert!((chair.distance_m - 2.0).abs() < 0.05);
        // A mask under the minimum size is never detected.
        let (inst, depth, k) = frame(2);
        let d = det
            .detect(&inst, &depth, &k, &pose, &lookup(), &mut rng)
            .unwrap();
        assert!(d.is_empty());
    }

    #[test]
    fn miss_rate_falls_with_area_and_confusion_stays_in_group() {
        let cfg = DetectionConfig {
            confusion_prob: 0.5,
            ..DetectionConfig::default()
        };
        let det = Detector::new(&cfg);
        assert!(det.miss_probability(0.001) > det.miss_probability(0.01));
        assert_eq!(det.miss_probability(0.0001), 1.0);
        let pose = camera_pose(&Point3::origin(), 0.0, 1.5, 0.0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut hits_small = 0;
        let mut hits_big = 0;
        let mut labels = HashSet::new();
        for _ in 0..400 {
            let (inst, depth, k) = frame(3); // 9 px = 0.0009 of the image
            hits_small += det
                .detect(&inst, &depth, &k, &pose, &lookup(), &mut rng)
                .unwrap()
                .len();
            let (inst, depth, k) = frame(30);
            for d in det
                .detect(&inst, &depth, &k, &pose, &lookup(), &mut rng)
                .unwrap()
            {
                hits_big += 1;
                labels.insert(d.category);
            }
        }
        assert!(hits_small < hits_big, "{hits_small} vs {hits_big}");
        assert!(hits_big > 390);
        assert!(labels.contains("chair") && labels.len() > 1);
        assert!(
            labels
                .iter()
                .all(|l| ["chair", "armchair", "office_chair"].contains(&l.as_str()))
        );
    }

    /// Issue 14: `distance_from = "agent-xz"` (3D-Mem's `filter_gobs_with_distance`) measures
    /// top-down from the agent. A chair low in the image, 2 m ahead and ~1.6 m below the camera,
    /// lies ~2.55 m from the camera but 2 m from the agent top-down: with a 2.3 m limit the
    /// camera distance drops it, the top-down one keeps it.
    #[test]
    fn the_distance_limit_is_measured_from_the_camera_or_top_down_from_the_agent() {
        let k = PinholeIntrinsics::from_hfov(100, 100, 90.0).unwrap();
        let mut inst = vec![0u32; 10_000];
        let mut depth = vec![0.0f32; 10_000];
        for v in 80..100u32 {
            for u in 40..60u32 {
                let i = (v * 100 + u) as usize;
                inst[i] = 5;
                depth[i] = 2.0;
            }
        }
        let pose = camera_pose(&Point3::origin(), 0.0, 1.5, 0.0);
        let run = |from| {
            let cfg = DetectionConfig {
                miss_prob_at_min: 0.0,
                confusion_prob: 0.0,
                max_distance_m: 2.3,
                distance_from: from,
                ..DetectionConfig::default()
            };
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
            Detector::new(&cfg)
                .detect(&inst, &depth, &k, &pose, &lookup(), &mut rng)
                .unwrap()
        };
        assert!(run(DistanceFrom::Camera).is_empty());
        let kept = run(DistanceFrom::AgentXz);
        assert_eq!(kept.len(), 1, "{kept:?}");
        let chair = &kept[0];
        let eye = pose.translation.vector;
        let top_down = (chair.center.x - eye.x).hypot(chair.center.z - eye.z);
        assert!((top_down - 2.0).abs() < 0.05, "{top_down}");
        // `distance_m` stays the distance from the camera.
        assert!(chair.distance_m > 2.4, "{}", chair.distance_m);
    }

    #[test]
    fn same_seed_same_detections() {
        let det = Detector::new(&DetectionConfig::default());
        let (inst, depth, k) = frame(12);
        let pose = camera_pose(&Point3::origin(), 0.3, 1.5, -0.5);
        let run = |seed| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            (0..20)
                .map(|_| {
                    det.detect(&inst, &depth, &k, &pose, &lookup(), &mut rng)
                        .unwrap()
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(run(3), run(3));
    }
}
