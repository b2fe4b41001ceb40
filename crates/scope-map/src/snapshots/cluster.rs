//! The clustering shared by both modes: bisecting 2-means ([`two_means`]) over top-down object
//! centres, groups placed on a frame that saw all of their objects, and the frame ranking.

use super::Snapshot;
use crate::objects::{FrameId, FrameRecord, MemoryObject, ObjectMemory};
use scope_core::InstanceId;
use scope_core::config::{FrameConfidence, SnapshotConfig};
use std::collections::BinaryHeap;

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

/// Whether `object` was detected often enough to be in a snapshot (`map.snapshot.min_detections`).
pub(super) fn detected_enough(object: &MemoryObject, cfg: &SnapshotConfig) -> bool {
    object.frames.len() >= cfg.min_detections as usize
}

/// The best of `candidates` for `group`: frames for which `backs` holds first, then the most
/// detected objects, then the highest summed confidence (of all the frame's detections, or of
/// the group's objects only: `how`), then the earliest. `None` when no candidate is a frame of
/// `memory`.
pub(super) fn best_frame<'m>(
    memory: &'m ObjectMemory,
    candidates: &[FrameId],
    group: &[InstanceId],
    how: FrameConfidence,
    backs: impl Fn(FrameId) -> bool,
) -> Option<&'m FrameRecord> {
    let confidence = |f: &FrameRecord| match how {
        FrameConfidence::All => f.confidence_sum(),
        FrameConfidence::Group => f.confidence_sum_of(group),
    };
    candidates
        .iter()
        .filter_map(|f| memory.frame(*f))
        .map(|f| (f, confidence(f)))
        .max_by(|(a, ca), (b, cb)| {
            backs(a.id)
                .cmp(&backs(b.id))
                .then(a.detections.len().cmp(&b.detections.len()))
                .then(ca.total_cmp(cb))
                .then(b.id.cmp(&a.id))
        })
        .map(|(f, _)| f)
}

/// Bisecting 2-means over `pool` (see the module doc): every group that some frame shows whole is
/// handed to `place` with those frames (sorted, non-empty), largest group first. Objects that are
/// not remembered, or detected in fewer than `cfg.min_detections` frames, are skipped; an object
/// without a frame (which `add_frame` never makes) is logged and left out.
pub(super) fn bisect(
    memory: &ObjectMemory,
    mut pool: Vec<InstanceId>,
    cfg: &SnapshotConfig,
    mut place: impl FnMut(Vec<InstanceId>, &[FrameId]),
) {
    let objects = memory.objects();
    pool.retain(|id| objects.get(id).is_some_and(|o| detected_enough(o, cfg)));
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

/// Clusters every remembered object of `memory` (detected in at least `cfg.min_detections`
/// frames) into snapshots from scratch (the `map.snapshot.incremental = false` mode of the module
/// doc): one snapshot per placed group, on its best ranked frame, largest group first. Two
/// snapshots may share a frame. Empty for an empty memory.
pub fn cluster_snapshots(memory: &ObjectMemory, cfg: &SnapshotConfig) -> Vec<Snapshot> {
    let mut out = Vec::new();
    let all: Vec<InstanceId> = memory.objects().keys().copied().collect();
    bisect(memory, all, cfg, |group, frames| {
        if let Some(frame) = best_frame(memory, frames, &group, cfg.frame_confidence, |_| false) {
            out.push(Snapshot {
                frame: frame.id,
                objects: group,
                image: frame.image.clone(),
            });
        }
    });
    out
}
