//! The FrontierExtractor actor: takes each step's occupancy grid off the grid channel, tracks
//! frontiers across steps (stable ids, §4), tells the driver the current frontiers, and turns
//! frontier snapshot frames from the snapshot channel into grounded VLM images the moment they
//! arrive (so each potential call can start as soon as its own image exists). Each grid update
//! and each snapshot runs in an `actor.frontiers` span (kind `grid` / `snapshot`) under the
//! driver's current step ([`StepSpan`]).

use crate::actors::perception::WorldCategories;
use crate::actors::{StepSpan, traced_blocking};
use crate::images::{ImageRole, image_id, vlm_image};
use crate::messages::{DriverEvent, FrontierInfo, Stop};
use crate::supervise::{ActorError, FaultPlan};
use crate::transport::{BlobSubscriber, FrameSubscriber, ReceivedBlob, ReceivedFrame};
use crate::wire::{GRID_EXPLORED, GRID_ISLAND, GRID_NAVIGABLE, OccupancyHeader};
use actix::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use scope_agent::policy::DetectedClass;
use scope_core::Point3;
use scope_core::config::ScopeConfig;
use scope_core::phase::phase;
use scope_core::world::World;
use scope_map::{Cell, Detector, FrontierId, FrontierTracker, GridWindow, OccupancyGrid};
use scope_vlm::Image;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use tokio::sync::mpsc::UnboundedSender;

const NAME: &str = "frontiers";

struct State {
    episode: u32,
    tracker: FrontierTracker,
    views: BTreeMap<FrontierId, (Point3, f32)>,
    images: BTreeMap<FrontierId, Arc<Image>>,
    detected: BTreeMap<FrontierId, Vec<DetectedClass>>,
    /// The agent's detector, run over each snapshot for the text description of a frontier
    /// (`scope-no-fimg`): its misses and confusions, never the renderer's truth.
    detector: Detector,
    /// Seed of the detector's draws; each snapshot draws from its own stream (seed, frontier),
    /// so the result does not depend on the order snapshots arrive in.
    detection_seed: u64,
    /// Whether frontiers are described in words (`method.policy.frontier_images = false`): only
    /// then is the detector run over their snapshots.
    describe_frontiers: bool,
    fault: FaultPlan,
}

/// The classes the agent's detector finds in a frontier snapshot, largest mask first.
fn detect_classes(st: &State, frame: &ReceivedFrame, world: &dyn World) -> Vec<DetectedClass> {
    let h = *frame.header();
    let k = h.intrinsics();
    let mut rng = ChaCha8Rng::seed_from_u64(st.detection_seed ^ (u64::from(h.view) << 20));
    let n = k.pixel_count().max(1) as f32;
    match st.detector.detect(
        frame.instance(),
        frame.depth_m(),
        &k,
        &h.pose(),
        &WorldCategories(world),
        &mut rng,
    ) {
        Ok(dets) => {
            let mut out: Vec<DetectedClass> = dets
                .into_iter()
                .map(|d| DetectedClass {
                    class: d.category,
                    pixel_share: d.pixels as f32 / n,
                })
                .collect();
            out.sort_by(|a, b| b.pixel_share.total_cmp(&a.pixel_share));
            out
        }
        Err(e) => {
            tracing::warn!(frontier = h.view, error = %e, "detection on a frontier snapshot failed");
            Vec::new()
        }
    }
}

/// The FrontierExtractor actor of one episode.
pub struct FrontierActor {
    state: Arc<Mutex<State>>,
    grids: Option<BlobSubscriber<OccupancyHeader>>,
    snapshots: Option<FrameSubscriber>,
    world: Arc<dyn World>,
    cfg: Arc<ScopeConfig>,
    inbox: UnboundedSender<DriverEvent>,
    step_span: StepSpan,
}

impl std::fmt::Debug for FrontierActor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrontierActor").finish_non_exhaustive()
    }
}

impl FrontierActor {
    /// A FrontierExtractor reading `grids` and `snapshots`, reporting to `inbox`; its work is
    /// traced under the step in `step_span`. `seed` is the episode's seed (the detector's draws
    /// on snapshots derive from it).
    #[allow(clippy::too_many_arguments)] // the actor's whole configuration, built once
    pub fn new(
        episode: u32,
        seed: u64,
        cfg: Arc<ScopeConfig>,
        world: Arc<dyn World>,
        grids: BlobSubscriber<OccupancyHeader>,
        snapshots: FrameSubscriber,
        inbox: UnboundedSender<DriverEvent>,
        fault: FaultPlan,
        step_span: StepSpan,
    ) -> Self {
        Self {
            state: Arc::new(Mutex::new(State {
                episode,
                tracker: FrontierTracker::new(&cfg.map.frontier),
                views: BTreeMap::new(),
                images: BTreeMap::new(),
                detected: BTreeMap::new(),
                detector: Detector::new(&cfg.map.detection),
                // Distinct from perception's stream (which uses `detection.seed ^ seed`).
                detection_seed: cfg.map.detection.seed ^ seed.rotate_left(17) ^ 0x5eed_f12e,
                describe_frontiers: !cfg.method.policy.frontier_images,
                fault,
            })),
            grids: Some(grids),
            snapshots: Some(snapshots),
            world,
            cfg,
            inbox,
            step_span,
        }
    }
}

fn lock(state: &Mutex<State>) -> std::sync::MutexGuard<'_, State> {
    state.lock().unwrap_or_else(|e| e.into_inner())
}

/// The occupancy grid of a grid sample.
pub fn grid_of(blob: &ReceivedBlob<OccupancyHeader>) -> Result<OccupancyGrid, ActorError> {
    let h = *blob.header();
    let window = GridWindow {
        min: Cell::new(h.min_x, h.min_z),
        width: h.width as usize,
        depth: h.depth as usize,
        cell_m: h.cell_m,
    };
    let bytes = blob.bytes();
    if bytes.len() != window.len() {
        return Err(ActorError::Transport {
            actor: NAME,
            message: format!(
                "grid sample of step {} holds {} cells, header says {}x{}",
                h.step,
                bytes.len(),
                h.width,
                h.depth
            ),
        });
    }
    Ok(OccupancyGrid {
        window,
        navigable: bytes.iter().map(|b| b & GRID_NAVIGABLE != 0).collect(),
        island: bytes.iter().map(|b| b & GRID_ISLAND != 0).collect(),
        explored: bytes.iter().map(|b| b & GRID_EXPLORED != 0).collect(),
        agent_cell: Cell::new(h.agent_cell_x, h.agent_cell_z),
        floor_y: h.floor_y,
    })
}

fn update(
    state: &Mutex<State>,
    blob: ReceivedBlob<OccupancyHeader>,
    live_map: bool,
) -> Result<DriverEvent, ActorError> {
    let h = *blob.header();
    let occ = grid_of(&blob)?;
    drop(blob);
    let mut st = lock(state);
    st.fault.check(NAME, h.step);
    let agent = Point3::new(h.agent_x, h.floor_y, h.agent_z);
    let upd = phase("frontiers", || st.tracker.update(&occ, &agent, h.step));
    for r in &upd.snapshot_requests {
        st.views.insert(r.frontier, (r.position, r.yaw_rad));
    }
    for id in &upd.removed {
        st.views.remove(id);
        st.images.remove(id);
        st.detected.remove(id);
    }
    let frontiers = st
        .tracker
        .frontiers()
        .iter()
        .map(|f| FrontierInfo {
            id: f.id,
            centroid: f.centroid,
            nav_point: f.nav_point,
            view_from: st.views.get(&f.id).copied().unwrap_or((agent, f.yaw_rad)),
            image: st.images.get(&f.id).cloned(),
            detected: st.detected.get(&f.id).cloned().unwrap_or_default(),
        })
        .collect();
    let live = live_map.then(|| {
        Arc::new(crate::live::LiveGrid {
            occupancy: occ,
            frontiers: st
                .tracker
                .frontiers()
                .iter()
                .map(|f| scope_map::Frontier {
                    image: None,
                    ..f.clone()
                })
                .collect(),
        })
    });
    Ok(DriverEvent::Frontiers {
        step: h.step,
        frontiers,
        live,
    })
}

impl Actor for FrontierActor {
    type Context = Context<Self>;

    fn started(&mut self, ctx: &mut Context<Self>) {
        if let Some(mut grids) = self.grids.take() {
            let state = self.state.clone();
            let inbox = self.inbox.clone();
            let live_map = self.cfg.runtime.live_map;
            let step_span = self.step_span.clone();
            ctx.spawn(actix::fut::wrap_future(async move {
                loop {
                    let ev = match grids.recv().await {
                        Ok(blob) => {
                            let st = state.clone();
                            let h = *blob.header();
                            let span = tracing::info_span!(parent: &step_span.current(),
                                "actor.frontiers", kind = "grid", episode = h.episode,
                                step = h.step);
                            traced_blocking(NAME, span, move || update(&st, blob, live_map)).await
                        }
                        Err(e) => Err(ActorError::Transport {
                            actor: NAME,
                            message: e.to_string(),
                        }),
                    };
                    let failed = ev.is_err();
                    let ev = ev.unwrap_or_else(DriverEvent::Failed);
                    if inbox.send(ev).is_err() || failed {
                        return;
                    }
                }
            }));
        }
        if let Some(mut snaps) = self.snapshots.take() {
            let state = self.state.clone();
            let inbox = self.inbox.clone();
            let world = self.world.clone();
            let size = self.cfg.vlm.image_size;
            let step_span = self.step_span.clone();
            ctx.spawn(actix::fut::wrap_future(async move {
                loop {
                    let frame = match snaps.recv().await {
                        Ok(f) => f,
                        Err(e) => {
                            let _ = inbox.send(DriverEvent::Failed(ActorError::Transport {
                                actor: NAME,
                                message: e.to_string(),
                            }));
                            return;
                        }
                    };
                    let st = state.clone();
                    let world = world.clone();
                    let fh = *frame.header();
                    let span = tracing::info_span!(parent: &step_span.current(),
                        "actor.frontiers", kind = "snapshot", episode = fh.episode,
                        step = fh.step, frontier = fh.view);
                    let made = traced_blocking(NAME, span, move || {
                        let h = *frame.header();
                        let episode = lock(&st).episode;
                        let id = FrontierId(h.view);
                        let img = phase("frontier_images", || {
                            vlm_image(
                                image_id(episode, ImageRole::Frontier(h.view)),
                                &frame.view(),
                                size,
                                world.as_ref(),
                                [h.position[0], h.position[2]],
                            )
                        })
                        .ok()
                        .map(Arc::new);
                        let mut guard = lock(&st);
                        let detected = if img.is_some() && guard.describe_frontiers {
                            phase("frontier_images", || {
                                detect_classes(&guard, &frame, world.as_ref())
                            })
                        } else {
                            Vec::new()
                        };
                        if let Some(img) = &img {
                            guard.images.insert(id, img.clone());
                            guard.detected.insert(id, detected.clone());
                        }
                        Ok(DriverEvent::FrontierImage {
                            frontier: id,
                            image: img,
                            detected,
                        })
                    })
                    .await;
                    let failed = made.is_err();
                    let ev = made.unwrap_or_else(DriverEvent::Failed);
                    if inbox.send(ev).is_err() || failed {
                        return;
                    }
                }
            }));
        }
    }
}

impl Handler<Stop> for FrontierActor {
    type Result = ();

    fn handle(&mut self, _msg: Stop, ctx: &mut Context<Self>) {
        ctx.stop();
    }
}
