//! Tests of both clustering modes and of downscaling.

use super::cluster::best_frame;
use super::{
    Snapshot, SnapshotMemory, cluster_snapshots, downscale_rgb, downscale_rgb_into, two_means,
};
use crate::detection::Detection;
use crate::objects::{FrameId, ObjectMemory};
use image::RgbImage;
use proptest::prelude::*;
use proptest::test_runner::TestCaseError;
use scope_core::InstanceId;
use scope_core::config::{DetectionConfig, FrameConfidence, SnapshotConfig};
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

/// Where the agent stands in the tests that do not move it: the origin.
fn here() -> Point3 {
    Point3::origin()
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

/// Every object of `m` detected in at least `min_detections` frames in exactly one snapshot and
/// any other in none, no frame backing two snapshots, and every snapshot's frame saw all of its
/// objects.
fn check_invariants(
    m: &ObjectMemory,
    snaps: &[Snapshot],
    min_detections: u32,
) -> Result<(), TestCaseError> {
    let mut objects = std::collections::BTreeSet::new();
    let mut frames = std::collections::BTreeSet::new();
    let enough = |o: &InstanceId| {
        m.objects()
            .get(o)
            .is_some_and(|o| o.frames.len() >= min_detections as usize)
    };
    for s in snaps {
        prop_assert!(frames.insert(s.frame), "two snapshots on {:?}", s.frame);
        let Some(fr) = m.frame(s.frame) else {
            return Err(TestCaseError::fail(format!("no frame {:?}", s.frame)));
        };
        for o in &s.objects {
            prop_assert!(fr.saw(*o), "{:?} did not see {}", s.frame, o);
            prop_assert!(objects.insert(*o), "{} in two snapshots", o);
            prop_assert!(m.objects().contains_key(o), "{} is not remembered", o);
            prop_assert!(enough(o), "{} is detected too rarely for a snapshot", o);
        }
    }
    prop_assert_eq!(
        objects.len(),
        m.objects().keys().filter(|o| enough(o)).count()
    );
    Ok(())
}

/// The reference code's settings (`config/reference.toml`), with `min_detections` free.
fn reference(min_detections: u32) -> SnapshotConfig {
    SnapshotConfig {
        recluster_touched: true,
        min_detections,
        prefer_kept_frames: false,
        frame_confidence: FrameConfidence::Group,
        ..SnapshotConfig::default()
    }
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
    let snaps = SnapshotMemory::new().update(&m, here(), &SnapshotConfig::default());
    assert_eq!(
        layout(&snaps),
        vec![(f0, ids(&[1, 3])), (f1, ids(&[2])), (f2, ids(&[4]))]
    );
    assert!(snaps[0].image.is_some());
    // The from-scratch clustering (incremental = false) still puts two snapshots on f0.
    let old = SnapshotMemory::new().update(&m, here(), &from_scratch());
    assert_eq!(
        layout(&old),
        layout(&cluster_snapshots(&m, &from_scratch()))
    );
    assert_eq!(old.iter().filter(|s| s.frame == f0).count(), 2);
    // Switching to incremental mid-episode merges them.
    let mut mem = SnapshotMemory::new();
    mem.update(&m, here(), &from_scratch());
    let merged = mem.update(&m, here(), &SnapshotConfig::default());
    check_invariants(&m, &merged, 1).unwrap();
    assert_eq!(merged.iter().filter(|s| s.frame == f0).count(), 1);
}

#[test]
fn a_new_object_far_away_leaves_the_snapshots_where_they_are() {
    let mut m = ObjectMemory::new(0.05);
    let p = Pose::identity();
    let cfg = SnapshotConfig::default();
    let mut mem = SnapshotMemory::new();
    let f0 = m.add_frame(0, p, &[det(1, 0.5, 0.0, 0.0), det(2, 0.5, 0.5, 0.0)], None);
    assert_eq!(
        layout(&mem.update(&m, here(), &cfg)),
        vec![(f0, ids(&[1, 2]))]
    );
    // Next step: a better view of 1 and 2, and object 9 20 m away.
    let f1 = m.add_frame(1, p, &[det(1, 0.9, 0.0, 0.0), det(2, 0.9, 0.5, 0.0)], None);
    let f2 = m.add_frame(2, p, &[det(9, 0.9, 20.0, 0.0)], None);
    let snaps = mem.update(&m, here(), &cfg);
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
    let pick = |backs: &dyn Fn(FrameId) -> bool| {
        best_frame(&m, &[f0, f1, f2], &[], FrameConfidence::All, backs).map(|f| f.id)
    };
    // More detections win; f1 and f2 tie on count and confidence: the earliest.
    assert_eq!(pick(&|_| false), Some(f1));
    // A frame backing a snapshot wins over any ranking; among those, the ranking decides.
    assert_eq!(pick(&|f| f == f0), Some(f0));
    assert_eq!(pick(&|f| f != f1), Some(f2));
    assert_eq!(
        best_frame(&m, &[FrameId(7)], &[], FrameConfidence::All, |_| true).map(|f| f.id),
        None
    );
}

#[test]
fn a_group_joins_the_snapshot_of_an_equally_good_frame() {
    let mut m = ObjectMemory::new(0.05);
    let p = Pose::identity();
    // 2 stands 6 m from 1 and 3; f0 saw 2 and 3, f1 saw 1 and 2: the bisection ends in single
    // objects, 1 first (on f1). 2 could go on f0 (the earlier of two equal frames) or f1.
    let f0 = m.add_frame(0, p, &[det(2, 0.5, 0.0, 0.0), det(3, 0.5, 6.0, 0.0)], None);
    let f1 = m.add_frame(1, p, &[det(1, 0.5, 6.0, 0.0), det(2, 0.5, 0.0, 0.0)], None);
    let snaps = SnapshotMemory::new().update(&m, here(), &SnapshotConfig::default());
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
    assert_eq!(
        layout(&mem.update(&m1, here(), &cfg)),
        vec![(f0, ids(&[1, 2]))]
    );
    // A memory in which f0 no longer saw 2: the snapshot goes, its objects are re-clustered.
    let mut m2 = ObjectMemory::new(0.05);
    m2.add_frame(0, p, &[det(1, 0.9, 0.0, 0.0)], None);
    let f1 = m2.add_frame(
        1,
        p,
        &[det(2, 0.9, 10.0, 0.0), det(3, 0.9, 10.5, 0.0)],
        None,
    );
    let snaps = mem.update(&m2, here(), &cfg);
    assert_eq!(layout(&snaps), vec![(f1, ids(&[2, 3])), (f0, ids(&[1]))]);
    // Objects the memory no longer has leave their snapshots.
    let mut m3 = ObjectMemory::new(0.05);
    m3.add_frame(0, p, &[det(5, 0.9, 0.0, 0.0)], None);
    assert_eq!(
        layout(&mem.update(&m3, here(), &cfg)),
        vec![(f0, ids(&[5]))]
    );
    assert!(
        mem.update(&ObjectMemory::new(0.05), here(), &cfg)
            .is_empty()
    );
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

/// `recluster_touched` (3D-Mem's `update_snapshots`): a snapshot holding an object near the
/// agent is dissolved and its objects clustered again with the new ones, so 1 and 2 move to the
/// frame that shows them with the new 3; the snapshot of 9, 20 m away, stays. By default the
/// snapshot of 1 and 2 stays, as its frame still saw both.
#[test]
fn snapshots_near_the_agent_are_clustered_again_when_recluster_touched() {
    let p = Pose::identity();
    let memory_after = |steps: usize| {
        let mut m = ObjectMemory::new(0.05);
        let f0 = m.add_frame(0, p, &[det(1, 0.5, 0.0, 0.0), det(2, 0.5, 0.5, 0.0)], None);
        let f1 = m.add_frame(0, p, &[det(9, 0.5, 20.0, 0.0)], None);
        let mut f2 = FrameId(99);
        if steps > 1 {
            f2 = m.add_frame(
                1,
                p,
                &[
                    det(1, 0.5, 0.0, 0.0),
                    det(2, 0.5, 0.5, 0.0),
                    det(3, 0.5, 0.0, 0.5),
                ],
                None,
            );
        }
        (m, [f0, f1, f2])
    };
    let (m0, _) = memory_after(1);
    let (m1, [f0, f1, f2]) = memory_after(2);
    let run = |cfg: &SnapshotConfig, agent: Point3| {
        let mut mem = SnapshotMemory::new();
        let first = layout(&mem.update(&m0, agent, cfg));
        assert_eq!(first, vec![(f0, ids(&[1, 2])), (f1, ids(&[9]))]);
        let snaps = mem.update(&m1, agent, cfg);
        check_invariants(&m1, &snaps, 1).unwrap();
        layout(&snaps)
    };
    let touched = SnapshotConfig {
        recluster_touched: true,
        ..SnapshotConfig::default()
    };
    assert_eq!(
        run(&touched, here()),
        vec![(f1, ids(&[9])), (f2, ids(&[1, 2, 3]))]
    );
    assert_eq!(
        run(&SnapshotConfig::default(), here()),
        vec![(f0, ids(&[1, 2])), (f1, ids(&[9])), (f2, ids(&[3]))]
    );
    // Standing by 9 instead: its snapshot is dissolved and re-made, 1 and 2 stay on f0.
    assert_eq!(
        run(&touched, Point3::new(20.0, 0.0, 0.0)),
        vec![(f0, ids(&[1, 2])), (f2, ids(&[3])), (f1, ids(&[9]))]
    );
    // Nothing lies within a radius of 0 m.
    let none = SnapshotConfig {
        touched_radius_m: 0.0,
        ..touched.clone()
    };
    assert_eq!(run(&none, here()), run(&SnapshotConfig::default(), here()));
    // From scratch the switch changes nothing.
    let scratch = SnapshotConfig {
        recluster_touched: true,
        ..from_scratch()
    };
    assert_eq!(
        layout(&SnapshotMemory::new().update(&m1, here(), &scratch)),
        layout(&cluster_snapshots(&m1, &from_scratch()))
    );
}

/// `min_detections` (3D-Mem's `min_detection`): an object detected in fewer frames is in no
/// snapshot, and joins one once it has been detected often enough.
#[test]
fn objects_detected_too_rarely_are_in_no_snapshot() {
    let p = Pose::identity();
    let cfg = SnapshotConfig {
        min_detections: 2,
        ..SnapshotConfig::default()
    };
    let mut m = ObjectMemory::new(0.05);
    let f0 = m.add_frame(0, p, &[det(1, 0.5, 0.0, 0.0), det(2, 0.5, 0.5, 0.0)], None);
    let f1 = m.add_frame(1, p, &[det(1, 0.5, 0.0, 0.0)], None);
    let mut mem = SnapshotMemory::new();
    // 2 was detected once: only 1 has a snapshot, on the frame with more detections.
    assert_eq!(layout(&mem.update(&m, here(), &cfg)), vec![(f0, ids(&[1]))]);
    assert_eq!(layout(&cluster_snapshots(&m, &cfg)), vec![(f0, ids(&[1]))]);
    assert_eq!(
        layout(&SnapshotMemory::new().update(&m, here(), &SnapshotConfig::default())),
        vec![(f0, ids(&[1, 2]))]
    );
    // Seen again, 2 joins the snapshot of a frame that saw it.
    let f2 = m.add_frame(2, p, &[det(2, 0.5, 0.5, 0.0)], None);
    let snaps = mem.update(&m, here(), &cfg);
    check_invariants(&m, &snaps, 2).unwrap();
    assert_eq!(layout(&snaps), vec![(f0, ids(&[1, 2]))]);
    assert!(f1 < f2);
}

/// `frame_confidence = "group"` (3D-Mem's `select_frame`): between two frames with as many
/// detections, the one that saw the group's objects with more confidence wins, however sure it
/// was of the rest. By default the summed confidence of all detections decides.
#[test]
fn frames_are_ranked_by_the_confidence_of_the_group_when_asked() {
    let p = Pose::identity();
    let mut m = ObjectMemory::new(0.05);
    let f0 = m.add_frame(0, p, &[det(5, 0.9, 10.0, 0.0)], None);
    let f1 = m.add_frame(1, p, &[det(1, 0.9, 0.0, 0.0), det(5, 0.1, 10.0, 0.0)], None);
    let f2 = m.add_frame(2, p, &[det(1, 0.3, 0.0, 0.0), det(5, 0.9, 10.0, 0.0)], None);
    let group = ids(&[1]);
    let pick = |how| best_frame(&m, &[f1, f2], &group, how, |_| false).map(|f| f.id);
    assert_eq!(pick(FrameConfidence::All), Some(f2));
    assert_eq!(pick(FrameConfidence::Group), Some(f1));
    // Through an update: 5 stays on f0 (kept), 1 is clustered alone.
    let run = |how| {
        let cfg = SnapshotConfig {
            frame_confidence: how,
            ..SnapshotConfig::default()
        };
        let mut m0 = ObjectMemory::new(0.05);
        m0.add_frame(0, p, &[det(5, 0.9, 10.0, 0.0)], None);
        let mut mem = SnapshotMemory::new();
        mem.update(&m0, here(), &cfg);
        layout(&mem.update(&m, here(), &cfg))
    };
    assert_eq!(
        run(FrameConfidence::All),
        vec![(f0, ids(&[5])), (f2, ids(&[1]))]
    );
    assert_eq!(
        run(FrameConfidence::Group),
        vec![(f0, ids(&[5])), (f1, ids(&[1]))]
    );
}

/// Issue 14: `prefer_kept_frames = false` (3D-Mem's `select_frame`, which prefers only the
/// frames picked earlier in the same `fit`). Object 3, new in the second update, was seen by f0
/// (which backs the kept snapshot of 1) and by f1 (more detections). By default it joins the
/// kept snapshot on f0; with the reference's preference it goes to the better ranked f1. When
/// the best ranked frame is the kept one, it joins that snapshot either way (no two snapshots
/// on one frame).
#[test]
fn a_group_prefers_kept_frames_only_when_asked() {
    let p = Pose::identity();
    let run = |prefer_kept_frames: bool, f1_dets: &[u32]| {
        let cfg = SnapshotConfig {
            min_detections: 2,
            prefer_kept_frames,
            ..SnapshotConfig::default()
        };
        let mut m = ObjectMemory::new(0.05);
        let f0 = m.add_frame(0, p, &[det(1, 0.5, 0.0, 0.0), det(3, 0.5, 0.5, 0.0)], None);
        let fa = m.add_frame(0, p, &[det(1, 0.5, 0.0, 0.0)], None);
        let mut mem = SnapshotMemory::new();
        // 3 was detected once: only 1 has a snapshot, on f0 (more detections than fa).
        assert_eq!(layout(&mem.update(&m, here(), &cfg)), vec![(f0, ids(&[1]))]);
        let dets: Vec<Detection> = f1_dets
            .iter()
            .map(|i| det(*i, 0.5, *i as f32 * 0.5, 0.0))
            .collect();
        let f1 = m.add_frame(1, p, &dets, None);
        let snaps = mem.update(&m, here(), &cfg);
        check_invariants(&m, &snaps, 2).unwrap();
        assert!(fa < f1);
        (layout(&snaps), f0, f1)
    };
    let (default, f0, _) = run(true, &[3, 4, 5]);
    assert_eq!(default, vec![(f0, ids(&[1, 3]))]);
    let (reference, f0, f1) = run(false, &[3, 4, 5]);
    assert_eq!(reference, vec![(f0, ids(&[1])), (f1, ids(&[3]))]);
    // f1 saw 3 alone: f0 ranks first and 3 joins the kept snapshot in both settings.
    for prefer in [true, false] {
        let (joined, f0, _) = run(prefer, &[3]);
        assert_eq!(
            joined,
            vec![(f0, ids(&[1, 3]))],
            "prefer_kept_frames = {prefer}"
        );
    }
}

/// Issue 14: a pruned object (`map.detection.cleanup_every_frames`, 3D-Mem's
/// `periodic_cleanup_objects`) leaves its snapshot at once ([`SnapshotMemory::forget`]): the
/// snapshot of 1 and 2 keeps 1 on its frame, the snapshot of 5 alone goes, and the next update
/// places nothing on a pruned object.
#[test]
fn pruned_objects_leave_their_snapshots() {
    let p = Pose::identity();
    let cfg = SnapshotConfig::default();
    let mut m = ObjectMemory::new(0.05);
    let f0 = m.add_frame(0, p, &[det(1, 0.9, 9.0, 0.0), det(2, 0.9, 9.5, 0.0)], None);
    m.add_frame(0, p, &[det(1, 0.9, 9.0, 0.0)], None);
    let f2 = m.add_frame(0, p, &[det(5, 0.9, -9.0, 0.0)], None);
    let mut mem = SnapshotMemory::new();
    assert_eq!(
        layout(&mem.update(&m, here(), &cfg)),
        vec![(f0, ids(&[1, 2])), (f2, ids(&[5]))]
    );
    let pruned = m.prune(here(), &DetectionConfig::default());
    assert_eq!(pruned, ids(&[2, 5]));
    mem.forget(&pruned);
    assert_eq!(layout(mem.snapshots()), vec![(f0, ids(&[1]))]);
    check_invariants(&m, mem.snapshots(), 1).unwrap();
    let snaps = mem.update(&m, here(), &cfg);
    check_invariants(&m, &snaps, 1).unwrap();
    assert_eq!(layout(&snaps), vec![(f0, ids(&[1]))]);
    // Without `forget`, the update alone drops the dangling ids as well.
    let mut m2 = ObjectMemory::new(0.05);
    m2.add_frame(0, p, &[det(1, 0.9, 9.0, 0.0), det(2, 0.9, 9.5, 0.0)], None);
    let mut stale = SnapshotMemory::new();
    stale.update(&m2, here(), &cfg);
    m2.prune(here(), &DetectionConfig::default());
    check_invariants(&m2, &stale.update(&m2, here(), &cfg), 1).unwrap();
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
    let img = downscale_rgb(&rgb, 3, 4, 4, 2).unwrap();
    assert_eq!(img.get_pixel(0, 0).0, [0, 0, 0]);
    assert_eq!(img.get_pixel(1, 1).0, [255, 255, 255]);
    assert!(downscale_rgb(&rgb, 3, 5, 4, 2).is_err());
    // The same picture as RGBA (alpha 7, ignored) gives the same image.
    let rgba: Vec<u8> = rgb
        .chunks_exact(3)
        .flat_map(|p| [p[0], p[1], p[2], 7])
        .collect();
    assert_eq!(downscale_rgb(&rgba, 4, 4, 4, 2).unwrap(), img);
    assert!(
        downscale_rgb(&rgba, 3, 4, 4, 2).is_err(),
        "RGBA bytes read as RGB"
    );
    assert!(downscale_rgb(&rgb[..32], 2, 4, 4, 2).is_err(), "2 channels");
}

/// The box filter written the plain way: every output pixel averages its own span of input.
fn downscale_plainly(rgb: &[u8], channels: usize, w: usize, h: usize, s: usize) -> Vec<u8> {
    let span = |o: usize, n: usize| {
        let a = o * n / s;
        (a, ((o + 1) * n / s).max(a + 1).min(n))
    };
    let mut out = vec![0u8; 3 * s * s];
    for oy in 0..s {
        let (y0, y1) = span(oy, h);
        for ox in 0..s {
            let (x0, x1) = span(ox, w);
            for c in 0..3 {
                let mut sum = 0u32;
                for y in y0..y1 {
                    for x in x0..x1 {
                        sum += u32::from(rgb[(y * w + x) * channels + c]);
                    }
                }
                let cnt = ((y1 - y0) * (x1 - x0)) as u32;
                out[(oy * s + ox) * 3 + c] = ((sum + cnt / 2) / cnt) as u8;
            }
        }
    }
    out
}

/// Spans of more than 257 rows (summed in 32 bits, not 16) give the plain filter's bytes too,
/// with every byte 255 (the largest sums).
#[test]
fn downscale_of_tall_spans_matches_the_plain_box_filter() {
    for (w, h, s) in [(3, 600, 2), (5, 1030, 4), (2, 515, 1)] {
        let rgb = vec![255u8; w * h * 3];
        let img = downscale_rgb(&rgb, 3, w as u32, h as u32, s as u32).unwrap();
        assert_eq!(
            img.into_raw(),
            downscale_plainly(&rgb, 3, w, h, s),
            "{w}x{h} to {s}"
        );
        let ramp: Vec<u8> = (0..w * h * 4).map(|i| (i % 251) as u8).collect();
        let img = downscale_rgb(&ramp, 4, w as u32, h as u32, s as u32).unwrap();
        assert_eq!(
            img.into_raw(),
            downscale_plainly(&ramp, 4, w, h, s),
            "{w}x{h} RGBA to {s}"
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    /// Shrinking, enlarging or both, RGB or RGBA: the one-pass filter gives the plain one's
    /// bytes.
    #[test]
    fn downscale_matches_the_plain_box_filter(
        w in 1usize..40, h in 1usize..40, s in 1usize..24, rgba in any::<bool>(), seed in any::<u64>(),
    ) {
        let channels = if rgba { 4 } else { 3 };
        let mut x = seed | 1;
        let rgb: Vec<u8> = (0..w * h * channels)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 24) as u8
            })
            .collect();
        let img = downscale_rgb(&rgb, channels, w as u32, h as u32, s as u32).unwrap();
        let portable = scope_core::isa::Isa::portable_in(|| {
            downscale_rgb(&rgb, channels, w as u32, h as u32, s as u32).unwrap()
        });
        prop_assert_eq!(&img, &portable, "the AVX2 and portable builds differ");
        let mut into = vec![1u8; s * s * 3];
        downscale_rgb_into(&rgb, channels, w as u32, h as u32, s as u32, &mut into).unwrap();
        prop_assert_eq!(&into, img.as_raw(), "into a buffer of its own");
        prop_assert_eq!(img.into_raw(), downscale_plainly(&rgb, channels, w, h, s));
    }
}

#[test]
fn downscaling_into_a_buffer_of_the_wrong_size_names_it() {
    let rgb = vec![9u8; 4 * 4 * 3];
    let mut short = vec![0u8; 2 * 2 * 3 - 1];
    let err = downscale_rgb_into(&rgb, 3, 4, 4, 2, &mut short).unwrap_err();
    assert!(
        matches!(
            err,
            crate::MapError::BufferSize {
                channel: "out",
                expected: 12,
                got: 11,
                ..
            }
        ),
        "{err:?}"
    );
    // The input is checked as `downscale_rgb` checks it.
    let mut out = vec![0u8; 12];
    assert!(downscale_rgb_into(&rgb[..47], 3, 4, 4, 2, &mut out).is_err());
    downscale_rgb_into(&rgb, 3, 4, 4, 2, &mut out).unwrap();
    assert_eq!(out, vec![9u8; 12]);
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

    /// Random frame sequences and agent positions, snapshots updated after every frame (and, in
    /// a second memory, only at random step ends), with the defaults or the reference code's
    /// settings (any `min_detections`), with or without object pruning after every frame, every
    /// 2nd or 3rd (issue 14): the invariants hold after every update, no snapshot or frame refers
    /// to a pruned object, kept snapshots (with `recluster_touched`: those with no object near
    /// the agent) keep their frame and objects, and a twin fed the same sequence agrees.
    #[test]
    fn incremental_snapshots_keep_their_invariants(frames in prop::collection::vec(
        prop::collection::vec((1u32..30, 0.1f32..1.0), 0..8), 1..24),
        ends in prop::collection::vec(any::<bool>(), 24),
        xs in prop::collection::vec((-10f32..10.0, -10f32..10.0), 30),
        agents in prop::collection::vec((-10f32..10.0, -10f32..10.0), 24),
        as_reference in any::<bool>(),
        min_detections in 1u32..4,
        prune_every in 0u32..4,
        prune_beyond_m in 0f32..8.0) {
        let cfg = if as_reference { reference(min_detections) } else { SnapshotConfig::default() };
        // Pruning (issue 14) after every `prune_every`-th frame (0: never), with the reference's
        // minimum of 2 detections and a random distance.
        let cleanup = DetectionConfig {
            cleanup_every_frames: prune_every,
            cleanup_distance_m: prune_beyond_m,
            ..DetectionConfig::default()
        };
        let (mut m, mut twin_m) = (ObjectMemory::new(0.05), ObjectMemory::new(0.05));
        let (mut each, mut twin) = (SnapshotMemory::new(), SnapshotMemory::new());
        let mut per_step = SnapshotMemory::new();
        for (step, f) in frames.iter().enumerate() {
            let dets: Vec<Detection> = f.iter().map(|(id, c)| {
                let (x, z) = xs[*id as usize];
                det(*id, *c, x, z)
            }).collect();
            let fid = m.add_frame(step as u32, Pose::identity(), &dets, None);
            twin_m.add_frame(step as u32, Pose::identity(), &dets, None);
            let agent = Point3::new(agents[step].0, 0.0, agents[step].1);
            let pruned = m.periodic_cleanup(fid, agent, &cleanup);
            prop_assert_eq!(&pruned, &twin_m.periodic_cleanup(fid, agent, &cleanup));
            for mem in [&mut each, &mut twin, &mut per_step] {
                mem.forget(&pruned);
                for s in mem.snapshots() {
                    prop_assert!(s.objects.iter().all(|o| m.objects().contains_key(o)),
                        "a pruned object is still in a snapshot");
                }
            }
            prop_assert!(m.frames().iter().all(|f| f.detections.iter()
                .all(|d| m.objects().get(&d.0).is_some_and(|o| o.frames.contains(&f.id)))),
                "a frame lists an object the memory does not tie to it");
            let near = |o: &InstanceId| {
                let c = m.objects()[o].center();
                (c.x - agent.x).powi(2) + (c.z - agent.z).powi(2)
                    < cfg.touched_radius_m * cfg.touched_radius_m
            };
            let before = layout(each.snapshots());
            let snaps = each.update(&m, agent, &cfg);
            check_invariants(&m, &snaps, cfg.min_detections)?;
            prop_assert_eq!(layout(&snaps), layout(&twin.update(&twin_m, agent, &cfg)));
            let now = layout(&snaps);
            for (frame, objs) in &before {
                if cfg.recluster_touched && objs.iter().any(near) {
                    continue;
                }
                let kept = now.iter().find(|(f, _)| f == frame);
                prop_assert!(kept.is_some_and(|(_, o)| objs.iter().all(|i| o.contains(i))),
                    "snapshot on {:?} lost objects", frame);
            }
            if ends[step] || step + 1 == frames.len() {
                check_invariants(&m, &per_step.update(&m, agent, &cfg), cfg.min_detections)?;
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
