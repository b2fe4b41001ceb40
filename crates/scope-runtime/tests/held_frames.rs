//! A world that holds its frames (as the habitat-sim bridge does: `World::render_held`) runs
//! an episode exactly as the same world rendering into the channel's samples: same subtasks,
//! same VLM exchanges and image hashes, and no frame ever rendered into a sample.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test fails loudly on a broken setup

use scope_core::config::ScopeConfig;
use scope_core::world::{
    FrameBuffers, HeldFrame, MoveOutcome, ObjectInfo, OwnedFrame, World, WorldError, WorldSource,
};
use scope_core::{InstanceId, PinholeIntrinsics, Point3, Pose, SceneId};
use scope_runtime::driver::NoProgress;
use scope_runtime::record::{EpisodeRecord, SubtaskRecord};
use scope_runtime::scheduler::{RunPlan, run};
use scope_runtime::spec::{Benchmark, EpisodeSpec, generated};
use scope_vlm::Gateway;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Counts of the two render paths.
#[derive(Debug, Default)]
struct Counts {
    held: AtomicUsize,
    into_buffers: AtomicUsize,
}

/// The embedded world, lending out every view as a held RGBA frame.
#[derive(Debug)]
struct Holding {
    inner: Arc<dyn World>,
    counts: Arc<Counts>,
}

impl World for Holding {
    fn scene_id(&self) -> &SceneId {
        self.inner.scene_id()
    }
    fn navigable_area_m2(&self) -> f32 {
        self.inner.navigable_area_m2()
    }
    fn render(
        &self,
        pose: &Pose,
        k: &PinholeIntrinsics,
        out: FrameBuffers<'_>,
    ) -> Result<(), WorldError> {
        self.counts.into_buffers.fetch_add(1, Ordering::Relaxed);
        self.inner.render(pose, k, out)
    }
    fn render_held(
        &self,
        pose: &Pose,
        k: &PinholeIntrinsics,
    ) -> Result<Option<Box<dyn HeldFrame>>, WorldError> {
        self.counts.held.fetch_add(1, Ordering::Relaxed);
        let mut f = OwnedFrame::zeroed(k);
        self.inner.render(pose, k, f.buffers())?;
        // As habitat-sim renders colour: RGBA, alpha 255.
        f.rgb = f
            .rgb
            .chunks_exact(3)
            .flat_map(|p| [p[0], p[1], p[2], 255])
            .collect();
        f.rgb_channels = 4;
        Ok(Some(Box::new(f)))
    }
    fn is_navigable(&self, p: &Point3) -> bool {
        self.inner.is_navigable(p)
    }
    fn snap_point(&self, p: &Point3) -> Result<Point3, WorldError> {
        self.inner.snap_point(p)
    }
    fn geodesic_distance(&self, from: &Point3, targets: &[Point3]) -> Result<f32, WorldError> {
        self.inner.geodesic_distance(from, targets)
    }
    fn shortest_path(&self, from: &Point3, to: &Point3) -> Result<Vec<Point3>, WorldError> {
        self.inner.shortest_path(from, to)
    }
    fn move_towards(
        &self,
        from: &Point3,
        to: &Point3,
        max_hop_m: f32,
    ) -> Result<MoveOutcome, WorldError> {
        self.inner.move_towards(from, to, max_hop_m)
    }
    fn object(&self, id: InstanceId) -> Result<ObjectInfo, WorldError> {
        self.inner.object(id)
    }
    fn objects(&self) -> Vec<ObjectInfo> {
        self.inner.objects()
    }
    fn category_of(&self, id: InstanceId) -> Option<&str> {
        self.inner.category_of(id)
    }
    fn room_type_at(&self, x: f32, z: f32) -> Option<String> {
        self.inner.room_type_at(x, z)
    }
}

/// A source handing out [`Holding`] worlds over another source's.
#[derive(Debug)]
struct HoldingSource {
    inner: Arc<dyn WorldSource>,
    counts: Arc<Counts>,
}

impl WorldSource for HoldingSource {
    fn scene_id(&self) -> &SceneId {
        self.inner.scene_id()
    }
    fn acquire(&self) -> Result<Arc<dyn World>, WorldError> {
        Ok(Arc::new(Holding {
            inner: self.inner.acquire()?,
            counts: self.counts.clone(),
        }))
    }
    fn release(&self, _world: Arc<dyn World>, _healthy: bool) {}
}

fn cfg() -> ScopeConfig {
    let mut cfg = ScopeConfig::default();
    cfg.agent.image_width = 96;
    cfg.agent.image_height = 96;
    cfg
}

fn run_all(episodes: Vec<EpisodeSpec>, cfg: &ScopeConfig, tag: &str) -> Vec<EpisodeRecord> {
    let plan = RunPlan {
        cfg: Arc::new(cfg.clone()),
        seed: 7,
        prefix: format!("heldframes_{}_{tag}", std::process::id()),
    };
    let mut sink = |_: &EpisodeRecord| Ok(());
    let vlm = cfg.vlm.clone();
    let out = run(
        episodes,
        &plan,
        move || Gateway::from_config(&vlm).map_err(|e| e.to_string()),
        Arc::new(NoProgress),
        &mut sink,
    )
    .unwrap();
    assert!(
        out.leftovers
            .iter()
            .all(|f| f.to_string_lossy().ends_with(".global_mgmt")),
        "only iceoryx2's per-prefix global_mgmt segment may stay: {:?}",
        out.leftovers
    );
    scope_runtime::transport::remove_leftovers(&plan.prefix).unwrap();
    assert!(scope_runtime::transport::leftover_files(&plan.prefix).is_empty());
    out.episodes
}

#[test]
fn an_episode_over_held_frames_matches_the_same_episode_over_samples() {
    let cfg = cfg();
    let plain = generated(Benchmark::Goat, 1, 3, &cfg).unwrap();
    let counts = Arc::new(Counts::default());
    let held: Vec<EpisodeSpec> = generated(Benchmark::Goat, 1, 3, &cfg)
        .unwrap()
        .into_iter()
        .map(|mut e| {
            e.world = Arc::new(HoldingSource {
                inner: e.world.clone(),
                counts: counts.clone(),
            });
            e
        })
        .collect();
    let a = run_all(plain, &cfg, "samples");
    let b = run_all(held, &cfg, "held");
    assert_eq!(a.len(), 1);
    let (a, b) = (&a[0], &b[0]);
    assert!(a.steps > 0 && !a.subtasks.is_empty(), "{a:?}");
    assert_eq!(a.status, b.status);
    assert_eq!(a.steps, b.steps);
    // Everything but the VLM latencies (wall time) is the same.
    let untimed = |r: &EpisodeRecord| -> Vec<SubtaskRecord> {
        let mut s = r.subtasks.clone();
        for t in &mut s {
            t.vlm.latency_s = 0.0;
            t.vlm.critical_s = 0.0;
        }
        s
    };
    let (sa, sb) = (untimed(a), untimed(b));
    for (x, y) in sa.iter().zip(&sb) {
        assert!(x == y, "subtask {} differs:\n{x:?}\n{y:?}", x.subtask);
    }
    assert_eq!(sa.len(), sb.len());
    let exchanges = |r: &EpisodeRecord| -> Vec<(String, String, Vec<String>)> {
        r.exchanges
            .iter()
            .map(|x| {
                (
                    x.kind.clone(),
                    x.response_text.clone(),
                    x.image_hashes.clone(),
                )
            })
            .collect()
    };
    // As a multiset: the calls of one step run together and are recorded as they finish,
    // whose order a loaded machine can change.
    let (mut xa, mut xb) = (exchanges(a), exchanges(b));
    xa.sort();
    xb.sort();
    assert_eq!(xa.len(), xb.len(), "as many exchanges");
    assert!(xa == xb, "same prompts' images and answers");
    let held_views = counts.held.load(Ordering::Relaxed);
    assert!(held_views >= b.steps as usize, "{held_views} views held");
    assert_eq!(
        counts.into_buffers.load(Ordering::Relaxed),
        0,
        "no view was rendered into the channel's samples"
    );
}
