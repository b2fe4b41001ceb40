//! Memory snapshots (METHOD.md §5): clusters of remembered objects, each shown by one frame.
//!
//! Clustering (the same in both modes below) starts from one group and repeatedly takes the
//! largest group (ties: the one with the smallest instance id): when some frame saw *all* of
//! its objects, the group is placed on one of those frames; otherwise it is bisected by 2-means
//! ([`two_means`]) over the objects' top-down centres (x, z; habitat frame, metres) and both
//! halves go back. A single object always has a frame (the one that detected it), so the loop
//! ends. Frames are ranked by the most detected objects, then the highest summed confidence of
//! their detections, then the earliest.
//!
//! - [`SnapshotMemory::update`] (`map.snapshot.incremental = true`, the default; 3D-Mem's
//!   hierarchical clustering is incremental too, `docs/fidelity.md` says where they differ)
//!   keeps the snapshots of the previous call: a snapshot whose frame still saw every one of its (still remembered) objects stays,
//!   with its objects, on that frame; any other is dissolved. Only the objects in no kept
//!   snapshot — new ones and those of dissolved snapshots — are clustered, starting from one
//!   group of them all. A group is placed on a frame that already backs a snapshot (kept, or made
//!   earlier in this call) when one of its candidate frames does, the best ranked of those;
//!   otherwise on the best ranked candidate. A group placed on a frame that backs a snapshot
//!   joins that snapshot (union of objects), so no two snapshots ever share a frame. Kept
//!   snapshots come first, in their previous order, then new ones in the order they were made.
//! - [`cluster_snapshots`] (`incremental = false`) clusters every object from scratch on every
//!   call, one snapshot per placed group on its best ranked frame: two groups can then land on
//!   one frame, and a snapshot can move to another frame from one step to the next.
//!
//! Either way every remembered object belongs to exactly one snapshot, and a snapshot's frame saw
//! every one of its objects. Everything is ordered by instance and frame id (no hash order), so
//! the same memory gives the same snapshots. Snapshot images are the frames' images at the VLM
//! resolution ([`downscale_rgb`]), shared, never full frames.

use crate::error::MapError;
use crate::objects::{FrameId, FrameRecord, ObjectMemory};
use image::RgbImage;
use scope_core::InstanceId;
use scope_core::config::SnapshotConfig;
use std::collections::{BTreeMap, BTreeSet, BinaryHeap};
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

/// Downscales an RGB frame (3 bytes per pixel, row-major) to `size × size` pixels with a box
/// filter (each output pixel averages the input pixels it covers).
///
/// # Errors
/// [`MapError::BufferSize`] when `rgb` does not hold `width · height · 3` bytes,
/// [`MapError::Image`] for an empty image or size.
pub fn downscale_rgb(rgb: &[u8], width: u32, height: u32, size: u32) -> Result<RgbImage, MapError> {
    let n = width as usize * height as usize * 3;
    if rgb.len() != n {
        return Err(MapError::BufferSize {
            channel: "rgb",
            width,
            height,
            expected: n,
            got: rgb.len(),
        });
    }
    if width == 0 || height == 0 || size == 0 {
        return Err(MapError::Image(format!(
            "cannot resize a {width}x{height} image to {size}x{size}"
        )));
    }
    let mut out = RgbImage::new(size, size);
    let (w, h) = (width as usize, height as usize);
    let s = size as usize;
    let buf: &mut [u8] = &mut out;
    for oy in 0..s {
        let y0 = oy * h / s;
        let y1 = ((oy + 1) * h / s).max(y0 + 1).min(h);
        for ox in 0..s {
            let x0 = ox * w / s;
            let x1 = ((ox + 1) * w / s).max(x0 + 1).min(w);
            let mut acc = [0u32; 3];
            for y in y0..y1 {
                let row = &rgb[(y * w + x0) * 3..(y * w + x1) * 3];
                for px in row.chunks_exact(3) {
                    acc[0] += px[0] as u32;
                    acc[1] += px[1] as u32;
                    acc[2] += px[2] as u32;
                }
            }
            let cnt = ((y1 - y0) * (x1 - x0)) as u32;
            let o = (oy * s + ox) * 3;
            for c in 0..3 {
                buf[o + c] = ((acc[c] + cnt / 2) / cnt) as u8;
            }
        }
    }
    Ok(out)
}

#[derive(PartialEq, Eq)]
struct Group(Vec<InstanceId>);
impl PartialOrd for Group {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Group {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        // Largest first; among equals the smallest first id first.
        self.0
            .len()
            .cmp(&other.0.len())
            .then_with(|| other.0.first().cmp(&self.0.first()))
    }
}

/// Bisects points (x, z) by 2-means: seeds are the point farthest from the mean and the point
/// farthest from that one; `iterations` Lloyd steps. Returns a side (false/true) per point; both
/// sides are non-empty for two or more points.
pub fn two_means(points: &[[f32; 2]], iterations: u32) -> Vec<bool> {
    let n = points.len();
    if n < 2 {
        return vec![false; n];
    }
    let d2 = |a: [f32; 2], b: [f32; 2]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
    let mean = points
        .iter()
        .fold([0.0, 0.0], |m, p| [m[0] + p[0], m[1] + p[1]]);
    let mean = [mean[0] / n as f32, mean[1] / n as f32];
    let far = |from: [f32; 2]| {
        (0..n)
            .max_by(|&i, &j| {
                d2(points[i], from)
                    .total_cmp(&d2(points[j], from))
                    .then(j.cmp(&i))
            })
            .unwrap_or(0)
    };
    let a = far(mean);
    let b = far(points[a]);
    let mut c = [points[a], points[b]];
    let mut side = vec![false; n];
    for _ in 0..iterations.max(1) {
        for (i, p) in points.iter().enumerate() {
            side[i] = d2(*p, c[1]) < d2(*p, c[0]);
        }
        for (k, ck) in c.iter_mut().enumerate() {
            let members: Vec<&[f32; 2]> = points
                .iter()
                .zip(&side)
                .filter(|(_, s)| **s == (k == 1))
                .map(|(p, _)| p)
                .collect();
            if !members.is_empty() {
                let m = members.len() as f32;
                *ck = [
                    members.iter().map(|p| p[0]).sum::<f32>() / m,
                    members.iter().map(|p| p[1]).sum::<f32>() / m,
                ];
            }
        }
    }
    let ones = side.iter().filter(|s| **s).count();
    if ones == 0 || ones == n {
        // Coincident centres: split by order.
        for (i, s) in side.iter_mut().enumerate() {
            *s = i >= n / 2;
        }
    }
    side
}

/// The frames of `memory` that saw every object of `group` (sorted); empty when there is none,
/// or when an object of the group is not remembered.
fn frames_showing(memory: &ObjectMemory, group: &[InstanceId]) -> Vec<FrameId> {
    let objects = memory.objects();
    let Some((first, rest)) = group.split_first() else {
        return Vec::new();
    };
    let Some(first) = objects.get(first) else {
        return Vec::new();
    };
    // An object's frame list is in observation order, so sorted: intersect by binary search.
    let mut frames = first.frames.clone();
    for id in rest {
        let Some(obj) = objects.get(id) else {
            return Vec::new();
        };
        frames.retain(|f| obj.frames.binary_search(f).is_ok());
        if frames.is_empty() {
            break;
        }
    }
    frames.retain(|f| memory.frame(*f).is_some());
    frames
}

/// The best of `candidates`: frames for which `backs` holds first, then the most detected
/// objects, then the highest summed confidence, then the earliest. `None` when no candidate is a
/// frame of `memory`.
fn best_frame<'m>(
    memory: &'m ObjectMemory,
    candidates: &[FrameId],
    backs: impl Fn(FrameId) -> bool,
) -> Option<&'m FrameRecord> {
    candidates
        .iter()
        .filter_map(|f| memory.frame(*f))
        .max_by(|a, b| {
            backs(a.id)
                .cmp(&backs(b.id))
                .then(a.detections.len().cmp(&b.detections.len()))
                .then(a.confidence_sum().total_cmp(&b.confidence_sum()))
                .then(b.id.cmp(&a.id))
        })
}

/// Bisecting 2-means over `pool` (see the module doc): every group that some frame shows whole is
/// handed to `place` with those frames (sorted, non-empty), largest group first. Objects that are
/// not remembered are skipped; an object without a frame (which `add_frame` never makes) is
/// logged and left out.
fn bisect(
    memory: &ObjectMemory,
    mut pool: Vec<InstanceId>,
    cfg: &SnapshotConfig,
    mut place: impl FnMut(Vec<InstanceId>, &[FrameId]),
) {
    let objects = memory.objects();
    pool.retain(|id| objects.contains_key(id));
    pool.sort_unstable();
    pool.dedup();
    let mut heap = BinaryHeap::new();
    if !pool.is_empty() {
        heap.push(Group(pool));
    }
    while let Some(Group(group)) = heap.pop() {
        let frames = frames_showing(memory, &group);
        if !frames.is_empty() {
            place(group, &frames);
            continue;
        }
        if group.len() == 1 {
            tracing::warn!(instance = %group[0], "object without a frame");
            continue;
        }
        let pts: Vec<[f32; 2]> = group
            .iter()
            .filter_map(|id| objects.get(id))
            .map(|o| {
                let c = o.center();
                [c.x, c.z]
            })
            .collect();
        let side = two_means(&pts, cfg.kmeans_iterations);
        let (a, b): (Vec<_>, Vec<_>) = group.iter().zip(&side).partition(|(_, s)| !**s);
        heap.push(Group(a.into_iter().map(|(id, _)| *id).collect()));
        heap.push(Group(b.into_iter().map(|(id, _)| *id).collect()));
    }
}

/// Clusters every remembered object of `memory` into snapshots from scratch (the
/// `map.snapshot.incremental = false` mode of the module doc): one snapshot per placed group, on
/// its best ranked frame, largest group first. Two snapshots may share a frame. Empty for an
/// empty memory.
pub fn cluster_snapshots(memory: &ObjectMemory, cfg: &SnapshotConfig) -> Vec<Snapshot> {
    let mut out = Vec::new();
    let all: Vec<InstanceId> = memory.objects().keys().copied().collect();
    bisect(memory, all, cfg, |group, frames| {
        if let Some(frame) = best_frame(memory, frames, |_| false) {
            out.push(Snapshot {
                frame: frame.id,
                objects: group,
                image: frame.image.clone(),
            });
        }
    });
    out
}

/// The memory snapshots of one episode, kept from step to step (see the module doc): make one per
/// episode with [`SnapshotMemory::new`] and call [`SnapshotMemory::update`] whenever the object
/// memory has grown.
#[derive(Clone, Debug, Default)]
pub struct SnapshotMemory {
    /// The snapshots of the last update: distinct frames, disjoint objects.
    snapshots: Vec<Snapshot>,
}

impl SnapshotMemory {
    /// No snapshots yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// The snapshots of the last [`SnapshotMemory::update`] (empty before the first).
    pub fn snapshots(&self) -> &[Snapshot] {
        &self.snapshots
    }

    /// Brings the snapshots up to date with `memory` and returns them: with
    /// `cfg.incremental`, keeps the snapshots that still hold and clusters only the objects in
    /// none of them (module doc); without it, clusters everything from scratch
    /// ([`cluster_snapshots`]). Every object of `memory` ends up in exactly one snapshot (bar an
    /// object without a frame, which cannot be made through [`ObjectMemory::add_frame`]). Never
    /// fails: snapshots of objects or frames `memory` no longer has are dissolved.
    pub fn update(&mut self, memory: &ObjectMemory, cfg: &SnapshotConfig) -> Vec<Snapshot> {
        if !cfg.incremental {
            self.snapshots = cluster_snapshots(memory, cfg);
            return self.snapshots.clone();
        }
        let objects = memory.objects();
        let mut snapshots: Vec<Snapshot> = Vec::with_capacity(self.snapshots.len());
        let mut by_frame: BTreeMap<FrameId, usize> = BTreeMap::new();
        let mut placed: BTreeSet<InstanceId> = BTreeSet::new();
        let mut dissolved = 0usize;
        for mut s in std::mem::take(&mut self.snapshots) {
            s.objects.retain(|id| objects.contains_key(id));
            let frame = memory
                .frame(s.frame)
                .filter(|f| !s.objects.is_empty() && s.objects.iter().all(|id| f.saw(*id)));
            let Some(frame) = frame else {
                dissolved += 1;
                continue;
            };
            // Snapshots made without `incremental` may overlap or share a frame: the first
            // keeps an object, and a frame's snapshots become one.
            s.objects.retain(|id| placed.insert(*id));
            if s.objects.is_empty() {
                continue;
            }
            match by_frame.get(&s.frame) {
                Some(&i) => join(&mut snapshots[i], s.objects),
                None => {
                    by_frame.insert(s.frame, snapshots.len());
                    s.image = frame.image.clone();
                    snapshots.push(s);
                }
            }
        }
        let kept = snapshots.len();
        let pool: Vec<InstanceId> = objects
            .keys()
            .filter(|id| !placed.contains(id))
            .copied()
            .collect();
        let clustered = pool.len();
        let mut joined = 0usize;
        bisect(memory, pool, cfg, |group, frames| {
            let Some(frame) = best_frame(memory, frames, |f| by_frame.contains_key(&f)) else {
                return;
            };
            match by_frame.get(&frame.id) {
                Some(&i) => {
                    joined += 1;
                    join(&mut snapshots[i], group);
                }
                None => {
                    by_frame.insert(frame.id, snapshots.len());
                    snapshots.push(Snapshot {
                        frame: frame.id,
                        objects: group,
                        image: frame.image.clone(),
                    });
                }
            }
        });
        tracing::debug!(
            kept,
            dissolved,
            clustered,
            joined,
            snapshots = snapshots.len(),
            "snapshots updated"
        );
        self.snapshots = snapshots;
        self.snapshots.clone()
    }
}

/// Adds `objects` to the snapshot, keeping its objects sorted.
fn join(snapshot: &mut Snapshot, objects: Vec<InstanceId>) {
    snapshot.objects.extend(objects);
    snapshot.objects.sort_unstable();
    snapshot.objects.dedup();
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detection::Detection;
    use proptest::prelude::*;
    use proptest::test_runner::TestCaseError;
    use scope_core::{Point3, Pose};

    fn det(id: u32, conf: f32, x: f32, z: f32) -> Detection {
        let c = Point3::new(x, 0.5, z);
        Detection {
            instance: InstanceId(id),
            category: "chair".into(),
            confidence: conf,
            pixels: 50,
            bbox_px: [0, 0, 1, 1],
            points: vec![c],
            center: c,
            distance_m: 1.0,
        }
    }

    fn ids(v: &[u32]) -> Vec<InstanceId> {
        v.iter().map(|i| InstanceId(*i)).collect()
    }

    /// (frame, objects) of each snapshot, in order.
    fn layout(snaps: &[Snapshot]) -> Vec<(FrameId, Vec<InstanceId>)> {
        snaps.iter().map(|s| (s.frame, s.objects.clone())).collect()
    }

    fn from_scratch() -> SnapshotConfig {
        SnapshotConfig {
            incremental: false,
            ..SnapshotConfig::default()
        }
    }

    /// Every object of `m` in exactly one snapshot, no frame backing two snapshots, and every
    /// snapshot's frame saw all of its objects.
    fn check_invariants(m: &ObjectMemory, snaps: &[Snapshot]) -> Result<(), TestCaseError> {
        let mut objects = std::collections::BTreeSet::new();
        let mut frames = std::collections::BTreeSet::new();
        for s in snaps {
            prop_assert!(frames.insert(s.frame), "two snapshots on {:?}", s.frame);
            let Some(fr) = m.frame(s.frame) else {
                return Err(TestCaseError::fail(format!("no frame {:?}", s.frame)));
            };
            for o in &s.objects {
                prop_assert!(fr.saw(*o), "{:?} did not see {}", s.frame, o);
                prop_assert!(objects.insert(*o), "{} in two snapshots", o);
            }
        }
        prop_assert_eq!(objects.len(), m.objects().len());
        Ok(())
    }

    /// Regression for issue 14 item 8: objects 1 and 3 stand 10 m apart and only frame f0 saw
    /// either of them, so two groups pick f0. From scratch they made two snapshots on f0; now
    /// the second joins the first.
    #[test]
    fn groups_picking_one_frame_make_one_snapshot() {
        let mut m = ObjectMemory::new(0.05);
        let p = Pose::identity();
        // Room A: 1 and 2 near x = 0; room B: 3 and 4 near x = 10. No frame saw 1 with 2, or 3
        // with 4, so the bisection goes down to single objects.
        let f0 = m.add_frame(
            0,
            p,
            &[det(1, 0.9, 0.0, 0.0), det(3, 0.9, 10.0, 0.0)],
            Some(RgbImage::new(4, 4)),
        );
        let f1 = m.add_frame(1, p, &[det(2, 0.9, 0.5, 0.0)], None);
        let f2 = m.add_frame(2, p, &[det(4, 0.9, 10.5, 0.0)], None);
        let snaps = SnapshotMemory::new().update(&m, &SnapshotConfig::default());
        assert_eq!(
            layout(&snaps),
            vec![(f0, ids(&[1, 3])), (f1, ids(&[2])), (f2, ids(&[4]))]
        );
        assert!(snaps[0].image.is_some());
        // The from-scratch clustering (incremental = false) still puts two snapshots on f0.
        let old = SnapshotMemory::new().update(&m, &from_scratch());
        assert_eq!(
            layout(&old),
            layout(&cluster_snapshots(&m, &from_scratch()))
        );
        assert_eq!(old.iter().filter(|s| s.frame == f0).count(), 2);
        // Switching to incremental mid-episode merges them.
        let mut mem = SnapshotMemory::new();
        mem.update(&m, &from_scratch());
        let merged = mem.update(&m, &SnapshotConfig::default());
        check_invariants(&m, &merged).unwrap();
        assert_eq!(merged.iter().filter(|s| s.frame == f0).count(), 1);
    }

    #[test]
    fn a_new_object_far_away_leaves_the_snapshots_where_they_are() {
        let mut m = ObjectMemory::new(0.05);
        let p = Pose::identity();
        let cfg = SnapshotConfig::default();
        let mut mem = SnapshotMemory::new();
        let f0 = m.add_frame(0, p, &[det(1, 0.5, 0.0, 0.0), det(2, 0.5, 0.5, 0.0)], None);
        assert_eq!(layout(&mem.update(&m, &cfg)), vec![(f0, ids(&[1, 2]))]);
        // Next step: a better view of 1 and 2, and object 9 20 m away.
        let f1 = m.add_frame(1, p, &[det(1, 0.9, 0.0, 0.0), det(2, 0.9, 0.5, 0.0)], None);
        let f2 = m.add_frame(2, p, &[det(9, 0.9, 20.0, 0.0)], None);
        let snaps = mem.update(&m, &cfg);
        assert_eq!(layout(&snaps), vec![(f0, ids(&[1, 2])), (f2, ids(&[9]))]);
        assert_eq!(layout(mem.snapshots()), layout(&snaps));
        // From scratch, 1 and 2 would move to the better view.
        assert_eq!(
            layout(&cluster_snapshots(&m, &cfg)),
            vec![(f1, ids(&[1, 2])), (f2, ids(&[9]))]
        );
    }

    #[test]
    fn a_frame_backing_a_snapshot_is_preferred_then_the_usual_ranking() {
        let mut m = ObjectMemory::new(0.05);
        let p = Pose::identity();
        let f0 = m.add_frame(0, p, &[det(1, 0.9, 0.0, 0.0), det(2, 0.9, 1.0, 0.0)], None);
        let f1 = m.add_frame(
            1,
            p,
            &[
                det(1, 0.2, 0.0, 0.0),
                det(3, 0.2, 2.0, 0.0),
                det(4, 0.2, 3.0, 0.0),
            ],
            None,
        );
        let f2 = m.add_frame(
            2,
            p,
            &[
                det(1, 0.2, 0.0, 0.0),
                det(3, 0.2, 2.0, 0.0),
                det(4, 0.2, 3.0, 0.0),
            ],
            None,
        );
        let pick =
            |backs: &dyn Fn(FrameId) -> bool| best_frame(&m, &[f0, f1, f2], backs).map(|f| f.id);
        // More detections win; f1 and f2 tie on count and confidence: the earliest.
        assert_eq!(pick(&|_| false), Some(f1));
        // A frame backing a snapshot wins over any ranking; among those, the ranking decides.
        assert_eq!(pick(&|f| f == f0), Some(f0));
        assert_eq!(pick(&|f| f != f1), Some(f2));
        assert_eq!(best_frame(&m, &[FrameId(7)], |_| true).map(|f| f.id), None);
    }

    #[test]
    fn a_group_joins_the_snapshot_of_an_equally_good_frame() {
        let mut m = ObjectMemory::new(0.05);
        let p = Pose::identity();
        // 2 stands 6 m from 1 and 3; f0 saw 2 and 3, f1 saw 1 and 2: the bisection ends in single
        // objects, 1 first (on f1). 2 could go on f0 (the earlier of two equal frames) or f1.
        let f0 = m.add_frame(0, p, &[det(2, 0.5, 0.0, 0.0), det(3, 0.5, 6.0, 0.0)], None);
        let f1 = m.add_frame(1, p, &[det(1, 0.5, 6.0, 0.0), det(2, 0.5, 0.0, 0.0)], None);
        let snaps = SnapshotMemory::new().update(&m, &SnapshotConfig::default());
        assert_eq!(layout(&snaps), vec![(f1, ids(&[1, 2])), (f0, ids(&[3]))]);
        assert_eq!(
            layout(&cluster_snapshots(&m, &from_scratch())),
            vec![(f1, ids(&[1])), (f0, ids(&[2])), (f0, ids(&[3]))]
        );
    }

    #[test]
    fn snapshots_that_no_longer_hold_are_dissolved() {
        let p = Pose::identity();
        let cfg = SnapshotConfig::default();
        let mut mem = SnapshotMemory::new();
        let mut m1 = ObjectMemory::new(0.05);
        let f0 = m1.add_frame(0, p, &[det(1, 0.9, 0.0, 0.0), det(2, 0.9, 10.0, 0.0)], None);
        assert_eq!(layout(&mem.update(&m1, &cfg)), vec![(f0, ids(&[1, 2]))]);
        // A memory in which f0 no longer saw 2: the snapshot goes, its objects are re-clustered.
        let mut m2 = ObjectMemory::new(0.05);
        m2.add_frame(0, p, &[det(1, 0.9, 0.0, 0.0)], None);
        let f1 = m2.add_frame(
            1,
            p,
            &[det(2, 0.9, 10.0, 0.0), det(3, 0.9, 10.5, 0.0)],
            None,
        );
        let snaps = mem.update(&m2, &cfg);
        assert_eq!(layout(&snaps), vec![(f1, ids(&[2, 3])), (f0, ids(&[1]))]);
        // Objects the memory no longer has leave their snapshots.
        let mut m3 = ObjectMemory::new(0.05);
        m3.add_frame(0, p, &[det(5, 0.9, 0.0, 0.0)], None);
        assert_eq!(layout(&mem.update(&m3, &cfg)), vec![(f0, ids(&[5]))]);
        assert!(mem.update(&ObjectMemory::new(0.05), &cfg).is_empty());
    }

    #[test]
    fn groups_follow_frames_and_space() {
        let mut m = ObjectMemory::new(0.05);
        let p = Pose::identity();
        // Room A objects 1, 2, 3 near (0, 0); room B objects 4, 5 near (10, 0).
        m.add_frame(0, p, &[det(1, 0.9, 0.0, 0.0), det(2, 0.8, 0.5, 0.0)], None);
        let fa = m.add_frame(
            1,
            p,
            &[
                det(1, 0.9, 0.0, 0.0),
                det(2, 0.8, 0.5, 0.0),
                det(3, 0.7, 0.0, 0.5),
            ],
            Some(RgbImage::new(8, 8)),
        );
        let fb = m.add_frame(
            2,
            p,
            &[det(4, 0.9, 10.0, 0.0), det(5, 0.2, 10.5, 0.0)],
            None,
        );
        let fb2 = m.add_frame(
            3,
            p,
            &[det(4, 0.9, 10.0, 0.0), det(5, 0.9, 10.5, 0.0)],
            None,
        );
        let snaps = cluster_snapshots(&m, &SnapshotConfig::default());
        assert_eq!(snaps.len(), 2);
        assert_eq!(
            snaps[0].objects,
            vec![InstanceId(1), InstanceId(2), InstanceId(3)]
        );
        assert_eq!(snaps[0].frame, fa);
        assert!(snaps[0].image.is_some());
        // Same object count in fb and fb2: the higher summed confidence wins.
        assert_eq!(snaps[1].frame, fb2);
        assert_ne!(snaps[1].frame, fb);
    }

    #[test]
    fn downscale_averages_blocks() {
        // 4 × 4 image, left half black, right half white → 2 × 2: black, white.
        let mut rgb = vec![0u8; 48];
        for y in 0..4 {
            for x in 2..4 {
                for c in 0..3 {
                    rgb[(y * 4 + x) * 3 + c] = 255;
                }
            }
        }
        let img = downscale_rgb(&rgb, 4, 4, 2).unwrap();
        assert_eq!(img.get_pixel(0, 0).0, [0, 0, 0]);
        assert_eq!(img.get_pixel(1, 1).0, [255, 255, 255]);
        assert!(downscale_rgb(&rgb, 5, 4, 2).is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// Random memories: every object lands in exactly one snapshot, and its frame saw all of
        /// the snapshot's objects.
        #[test]
        fn every_object_in_exactly_one_snapshot(frames in prop::collection::vec(
            prop::collection::vec((1u32..30, 0.1f32..1.0), 1..8), 1..20),
            xs in prop::collection::vec((-10f32..10.0, -10f32..10.0), 30)) {
            let mut m = ObjectMemory::new(0.05);
            for (step, f) in frames.iter().enumerate() {
                let dets: Vec<Detection> = f.iter().map(|(id, c)| {
                    let (x, z) = xs[*id as usize];
                    det(*id, *c, x, z)
                }).collect();
                m.add_frame(step as u32, Pose::identity(), &dets, None);
            }
            let snaps = cluster_snapshots(&m, &SnapshotConfig::default());
            let mut seen = std::collections::BTreeSet::new();
            for s in &snaps {
                let fr = m.frame(s.frame).unwrap();
                for o in &s.objects {
                    prop_assert!(fr.saw(*o));
                    prop_assert!(seen.insert(*o));
                }
            }
            prop_assert_eq!(seen.len(), m.objects().len());
        }

        /// Random frame sequences, snapshots updated after every frame (and, in a second memory,
        /// only at random step ends): the invariants hold after every update, kept snapshots
        /// keep their frame and objects, and a twin fed the same sequence agrees.
        #[test]
        fn incremental_snapshots_keep_their_invariants(frames in prop::collection::vec(
            prop::collection::vec((1u32..30, 0.1f32..1.0), 0..8), 1..24),
            ends in prop::collection::vec(any::<bool>(), 24),
            xs in prop::collection::vec((-10f32..10.0, -10f32..10.0), 30)) {
            let cfg = SnapshotConfig::default();
            let (mut m, mut twin_m) = (ObjectMemory::new(0.05), ObjectMemory::new(0.05));
            let (mut each, mut twin) = (SnapshotMemory::new(), SnapshotMemory::new());
            let mut per_step = SnapshotMemory::new();
            for (step, f) in frames.iter().enumerate() {
                let dets: Vec<Detection> = f.iter().map(|(id, c)| {
                    let (x, z) = xs[*id as usize];
                    det(*id, *c, x, z)
                }).collect();
                m.add_frame(step as u32, Pose::identity(), &dets, None);
                twin_m.add_frame(step as u32, Pose::identity(), &dets, None);
                let before = layout(each.snapshots());
                let snaps = each.update(&m, &cfg);
                check_invariants(&m, &snaps)?;
                prop_assert_eq!(layout(&snaps), layout(&twin.update(&twin_m, &cfg)));
                let now = layout(&snaps);
                for (frame, objs) in &before {
                    let kept = now.iter().find(|(f, _)| f == frame);
                    prop_assert!(kept.is_some_and(|(_, o)| objs.iter().all(|i| o.contains(i))),
                        "snapshot on {:?} lost objects", frame);
                }
                if ends[step] || step + 1 == frames.len() {
                    check_invariants(&m, &per_step.update(&m, &cfg))?;
                }
            }
        }

        #[test]
        fn two_means_splits_nonempty(pts in prop::collection::vec((-5f32..5.0, -5f32..5.0), 2..40)) {
            let p: Vec<[f32; 2]> = pts.iter().map(|(x, z)| [*x, *z]).collect();
            let s = two_means(&p, 10);
            let ones = s.iter().filter(|b| **b).count();
            prop_assert!(ones > 0 && ones < p.len());
        }
    }
}
