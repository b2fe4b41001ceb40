//! The incremental mode: [`SnapshotMemory`] keeps the snapshots of an episode from step to step.

use super::Snapshot;
use super::cluster::{best_frame, bisect, cluster_snapshots, detected_enough};
use crate::objects::{FrameId, ObjectMemory};
use scope_core::config::SnapshotConfig;
use scope_core::{InstanceId, Point3};
use std::collections::{BTreeMap, BTreeSet};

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

    /// Drops the `pruned` objects (as [`ObjectMemory::prune`] returns them) from every
    /// snapshot, and snapshots left without objects, so no snapshot refers to an object the
    /// memory no longer has. The rest stay on their frames (which still saw their remaining
    /// objects), as in 3D-Mem's `periodic_cleanup_objects`; the next
    /// [`SnapshotMemory::update`] clusters as usual.
    pub fn forget(&mut self, pruned: &[InstanceId]) {
        if pruned.is_empty() {
            return;
        }
        let pruned: BTreeSet<InstanceId> = pruned.iter().copied().collect();
        for s in &mut self.snapshots {
            s.objects.retain(|id| !pruned.contains(id));
        }
        self.snapshots.retain(|s| !s.objects.is_empty());
    }

    /// Brings the snapshots up to date with `memory` and returns them: with
    /// `cfg.incremental`, keeps the snapshots that still hold and clusters only the objects in
    /// none of them (module doc); without it, clusters everything from scratch
    /// ([`cluster_snapshots`]). `agent` is where the agent stands (habitat frame, metres): with
    /// `cfg.recluster_touched`, every snapshot holding an object whose top-down centre lies
    /// within `cfg.touched_radius_m` of it is dissolved first. Every object of `memory` detected
    /// in at least `cfg.min_detections` frames ends up in exactly one snapshot, any other in none
    /// (bar an object without a frame, which cannot be made through [`ObjectMemory::add_frame`]).
    /// Never fails: snapshots of objects or frames `memory` no longer has are dissolved.
    pub fn update(
        &mut self,
        memory: &ObjectMemory,
        agent: Point3,
        cfg: &SnapshotConfig,
    ) -> Vec<Snapshot> {
        if !cfg.incremental {
            self.snapshots = cluster_snapshots(memory, cfg);
            return self.snapshots.clone();
        }
        let objects = memory.objects();
        let radius2 = cfg.touched_radius_m * cfg.touched_radius_m;
        let near_agent = |id: &InstanceId| {
            objects.get(id).is_some_and(|o| {
                let c = o.center();
                (c.x - agent.x).powi(2) + (c.z - agent.z).powi(2) < radius2
            })
        };
        let mut snapshots: Vec<Snapshot> = Vec::with_capacity(self.snapshots.len());
        let mut by_frame: BTreeMap<FrameId, usize> = BTreeMap::new();
        let mut placed: BTreeSet<InstanceId> = BTreeSet::new();
        let (mut dissolved, mut touched) = (0usize, 0usize);
        for mut s in std::mem::take(&mut self.snapshots) {
            s.objects
                .retain(|id| objects.get(id).is_some_and(|o| detected_enough(o, cfg)));
            if cfg.recluster_touched && s.objects.iter().any(near_agent) {
                touched += 1;
                continue;
            }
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
            .iter()
            .filter(|(id, o)| !placed.contains(id) && detected_enough(o, cfg))
            .map(|(id, _)| *id)
            .collect();
        let clustered = pool.len();
        let mut joined = 0usize;
        // A frame backs a kept snapshot when its index is below `kept`; without
        // `prefer_kept_frames` (the reference code) only frames of snapshots made in this call
        // are preferred, but a group landing on a kept snapshot's frame still joins it.
        let preferred = |by_frame: &BTreeMap<FrameId, usize>, f: FrameId| {
            by_frame
                .get(&f)
                .is_some_and(|&i| cfg.prefer_kept_frames || i >= kept)
        };
        bisect(memory, pool, cfg, |group, frames| {
            let Some(frame) = best_frame(memory, frames, &group, cfg.frame_confidence, |f| {
                preferred(&by_frame, f)
            }) else {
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
            touched,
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
