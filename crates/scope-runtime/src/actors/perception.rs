//! The Perception actor: takes frames off the frame channel (zero-copy samples, woken through
//! the event service's fd), integrates depth into the free-space volume, detects objects, keeps
//! the object memory and its snapshot images, and after a step's last view publishes the
//! occupancy grid on the grid channel and tells the driver what memory holds. It also answers
//! planning queries on the agent's own map. Frames are processed strictly in order by one
//! receive loop; the CPU work runs on the blocking pool. With
//! `map.detection.cleanup_every_frames` the object memory is pruned after every N-th frame
//! (3D-Mem's `periodic_cleanup_objects`). Every frame is processed in an `actor.perception`
//! span (kind `frame`) under the driver's current step ([`StepSpan`]), every planning query in
//! one under the span its message carries.

use crate::actors::{StepSpan, traced_blocking};
use crate::crops::{CropPlan, cut_crop, plan_crop};
use crate::images::{ImageRole, image_id, visible_instances};
use crate::messages::{DriverEvent, Hop, Moved, PlanHop, PlanTarget, Stop};
use crate::supervise::{ActorError, FaultPlan};
use crate::transport::{BlobPublisher, FrameSubscriber, ReceivedFrame};
use crate::wire::{GRID_EXPLORED, GRID_ISLAND, GRID_NAVIGABLE, OccupancyHeader};
use actix::prelude::*;
use rand_chacha::ChaCha8Rng;
use scope_agent::policy::{MemoryObjectView, MemorySnapshot};
use scope_core::config::ScopeConfig;
use scope_core::phase::phase;
use scope_core::world::World;
use scope_core::{InstanceId, Point3};
use scope_map::detection::CategoryLookup;
use scope_map::objects::FrameId;
use scope_map::{
    Detector, FreeSpaceMap, ObjectMemory, OccupancyGrid, PlanningGrid, SnapshotMemory,
};
use scope_vlm::Image;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use tokio::sync::mpsc::UnboundedSender;

const NAME: &str = "perception";

fn map_err(e: impl std::fmt::Display) -> ActorError {
    ActorError::Map {
        actor: NAME,
        message: e.to_string(),
    }
}

/// Categories from the world, for the detector's noise model (which confuses and misses on
/// top of the renderer's instance channel).
pub(crate) struct WorldCategories<'a>(pub(crate) &'a dyn World);

impl CategoryLookup for WorldCategories<'_> {
    fn category(&self, id: InstanceId) -> Option<&str> {
        self.0.category_of(id)
    }
}

/// What perception knows about an episode.
struct State {
    episode: u32,
    cfg: Arc<ScopeConfig>,
    world: Arc<dyn World>,
    map: FreeSpaceMap,
    detector: Detector,
    memory: ObjectMemory,
    snapshots: SnapshotMemory,
    rng: ChaCha8Rng,
    /// The picture of every kept frame (one with detections), at the snapshot size.
    frame_images: BTreeMap<FrameId, Arc<Image>>,
    /// Crop plans of every detection of a kept frame (`map.snapshot.object_crops`).
    crop_plans: BTreeMap<(FrameId, InstanceId), CropPlan>,
    /// Crops cut for the snapshots shown, per (frame, object); dropped when no longer shown.
    crops: BTreeMap<(FrameId, InstanceId), Arc<Image>>,
    planning: Option<PlanningGrid>,
    grids: BlobPublisher<OccupancyHeader>,
    fault: FaultPlan,
}

impl std::fmt::Debug for State {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PerceptionState")
            .field("episode", &self.episode)
            .field("frames", &self.memory.frames().len())
            .field("objects", &self.memory.objects().len())
            .finish()
    }
}

/// The Perception actor of one episode.
#[derive(Debug)]
pub struct PerceptionActor {
    state: Arc<Mutex<State>>,
    frames: Option<FrameSubscriber>,
    inbox: UnboundedSender<DriverEvent>,
    step_span: StepSpan,
}

impl PerceptionActor {
    /// A Perception actor starting at `start` (floor point), reading `frames`, publishing on
    /// `grids`, reporting to `inbox`; frames are traced under the step in `step_span`.
    ///
    /// # Errors
    /// [`ActorError::Map`] when the map cannot be set up.
    #[allow(clippy::too_many_arguments)] // the actor's whole configuration, built once
    pub fn new(
        episode: u32,
        seed: u64,
        cfg: Arc<ScopeConfig>,
        world: Arc<dyn World>,
        start: Point3,
        frames: FrameSubscriber,
        grids: BlobPublisher<OccupancyHeader>,
        inbox: UnboundedSender<DriverEvent>,
        fault: FaultPlan,
        step_span: StepSpan,
    ) -> Result<Self, ActorError> {
        use rand::SeedableRng as _;
        let map = FreeSpaceMap::new(&cfg.map, &cfg.agent, &start).map_err(map_err)?;
        let state = State {
            episode,
            detector: Detector::new(&cfg.map.detection),
            memory: ObjectMemory::new(cfg.map.detection.point_grid_m),
            snapshots: SnapshotMemory::new(),
            rng: ChaCha8Rng::seed_from_u64(cfg.map.detection.seed ^ seed),
            cfg,
            world,
            map,
            frame_images: BTreeMap::new(),
            crop_plans: BTreeMap::new(),
            crops: BTreeMap::new(),
            planning: None,
            grids,
            fault,
        };
        Ok(Self {
            state: Arc::new(Mutex::new(state)),
            frames: Some(frames),
            inbox,
            step_span,
        })
    }
}

impl State {
    /// Bytes the episode's map and kept frame pictures hold (for memory reports).
    fn heap_bytes(&self) -> usize {
        self.map.heap_bytes()
            + self
                .frame_images
                .values()
                .map(|i| i.rgb.len())
                .sum::<usize>()
    }
}

fn lock(state: &Mutex<State>) -> std::sync::MutexGuard<'_, State> {
    state.lock().unwrap_or_else(|e| e.into_inner())
}

/// Integrates one frame; after the step's last view, publishes the grid and returns what the
/// driver needs.
fn process(state: &Mutex<State>, frame: ReceivedFrame) -> Result<Option<DriverEvent>, ActorError> {
    let mut st = lock(state);
    let st = &mut *st;
    let h = *frame.header();
    st.fault.check(NAME, h.step);
    let k = h.intrinsics();
    let pose = h.pose();
    phase("integrate", || st.map.integrate(frame.depth_m(), &k, &pose)).map_err(map_err)?;
    let world: &dyn World = st.world.as_ref();
    let dets = phase("detect", || {
        st.detector.detect(
            frame.instance(),
            frame.depth_m(),
            &k,
            &pose,
            &WorldCategories(world),
            &mut st.rng,
        )
    })
    .map_err(map_err)?;
    let size = st.cfg.map.snapshot.image_size;
    let last = h.view + 1 >= h.views_in_step;
    // The frame's picture is kept once, in `frame_images` (the memory keeps none of its own).
    let fid = phase("objects", || st.memory.add_frame(h.step, pose, &dets, None));
    let mut forward = None;
    // Only a frame with detections (a snapshot may show it) or the step's forward view needs
    // its picture.
    if !dets.is_empty() || last {
        let view = frame.view();
        let small = phase("downscale", || {
            crate::images::downscaled(view.rgb, view.rgb_channels, k.width, k.height, size)
        })
        .map_err(map_err)?;
        let stride = (k.width / size).max(1) as usize;
        let inst = every_nth(frame.instance(), k.width as usize, stride);
        let img = Image::from_rgb(
            image_id(st.episode, ImageRole::Frame(fid.0)),
            size,
            size,
            small,
        )
        .map_err(map_err)?
        .with_grounding(
            visible_instances(&inst, world),
            world.room_type_at(pose.translation.x, pose.translation.z),
        );
        let img = Arc::new(img);
        if !dets.is_empty() {
            st.frame_images.insert(fid, img.clone());
            if st.cfg.map.snapshot.object_crops {
                for d in &dets {
                    if let Some(plan) = plan_crop(
                        d.bbox_px,
                        k.width,
                        k.height,
                        frame.instance(),
                        size,
                        &st.cfg.map.snapshot,
                        world,
                    ) {
                        st.crop_plans.insert((fid, d.instance), plan);
                    }
                }
            }
        }
        if last {
            forward = Some(img);
        }
    }
    drop(frame);
    let agent = Point3::new(pose.translation.x, st.map.floor_y(), pose.translation.z);
    // Object pruning (`map.detection.cleanup_every_frames`; off by default): pruned objects
    // leave the memory, the snapshots, and the crops and images kept for them.
    let pruned = phase("objects", || {
        st.memory
            .periodic_cleanup(fid, agent, &st.cfg.map.detection)
    });
    if !pruned.is_empty() {
        st.snapshots.forget(&pruned);
        let gone = |i: &InstanceId| pruned.binary_search(i).is_ok();
        st.crop_plans.retain(|(_, i), _| !gone(i));
        st.crops.retain(|(_, i), _| !gone(i));
        let memory = &st.memory;
        st.frame_images
            .retain(|f, _| memory.frame(*f).is_some_and(|r| !r.detections.is_empty()));
    }
    if !last {
        return Ok(None);
    }
    let occ = phase("occupancy", || st.map.occupancy(&agent));
    phase("occupancy", || {
        publish_grid(&st.grids, &occ, st.episode, h.step, &agent)
    })?;
    st.planning = Some(phase("planning", || {
        PlanningGrid::build(&occ, &st.cfg.map.planning)
    }));
    let clustered = phase("snapshots", || {
        st.snapshots.update(&st.memory, agent, &st.cfg.map.snapshot)
    });
    let mut shown_crops: BTreeMap<(FrameId, InstanceId), Arc<Image>> = BTreeMap::new();
    let mut snapshots = Vec::with_capacity(clustered.len());
    for s in clustered {
        let Some(image) = st.frame_images.get(&s.frame).cloned() else {
            continue;
        };
        let Some(frame_rec) = st.memory.frame(s.frame) else {
            continue;
        };
        let eye = frame_rec.world_from_camera.translation;
        let mut objects = Vec::with_capacity(s.objects.len());
        for i in &s.objects {
            let Some(o) = st.memory.objects().get(i) else {
                continue;
            };
            let key = (s.frame, *i);
            let crop = match st.crops.get(&key) {
                Some(c) => Some(c.clone()),
                None => st.crop_plans.get(&key).and_then(|plan| {
                    let id = image_id(
                        st.episode,
                        ImageRole::Crop {
                            frame: s.frame.0,
                            instance: i.0,
                        },
                    );
                    cut_crop(&image, plan, id)
                        .map_err(|e| tracing::warn!(error = %e, "cannot cut an object crop"))
                        .ok()
                        .map(Arc::new)
                }),
            };
            if let Some(c) = &crop {
                shown_crops.insert(key, c.clone());
            }
            objects.push(MemoryObjectView {
                instance: *i,
                class: o.class().to_owned(),
                crop,
            });
        }
        snapshots.push(MemorySnapshot {
            image,
            view_point_xz: [eye.x, eye.z],
            objects,
        });
    }
    // Cached per (frame, object) while shown; snapshots change rarely, so this stays small.
    st.crops = shown_crops;
    Ok(Some(DriverEvent::Perceived {
        step: h.step,
        snapshots,
        forward,
        map_bytes: st.heap_bytes(),
    }))
}

fn publish_grid(
    grids: &BlobPublisher<OccupancyHeader>,
    occ: &OccupancyGrid,
    episode: u32,
    step: u32,
    agent: &Point3,
) -> Result<(), ActorError> {
    let w = &occ.window;
    let header = OccupancyHeader {
        episode,
        step,
        width: w.width as u32,
        depth: w.depth as u32,
        min_x: w.min.x,
        min_z: w.min.z,
        cell_m: w.cell_m,
        floor_y: occ.floor_y,
        agent_x: agent.x,
        agent_z: agent.z,
        agent_cell_x: occ.agent_cell.x,
        agent_cell_z: occ.agent_cell.z,
    };
    let transport = |e: crate::transport::TransportError| ActorError::Transport {
        actor: NAME,
        message: e.to_string(),
    };
    let mut loan = grids.loan(header, w.len()).map_err(transport)?;
    for (i, b) in loan.bytes().iter_mut().enumerate() {
        *b = (u8::from(occ.navigable[i]) * GRID_NAVIGABLE)
            | (u8::from(occ.island[i]) * GRID_ISLAND)
            | (u8::from(occ.explored[i]) * GRID_EXPLORED);
    }
    loan.send().map_err(transport)
}

impl Actor for PerceptionActor {
    type Context = Context<Self>;

    fn started(&mut self, ctx: &mut Context<Self>) {
        let Some(mut frames) = self.frames.take() else {
            return;
        };
        let state = self.state.clone();
        let inbox = self.inbox.clone();
        let step_span = self.step_span.clone();
        ctx.spawn(actix::fut::wrap_future(async move {
            loop {
                let frame = match frames.recv().await {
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
                let h = *frame.header();
                let span = tracing::info_span!(parent: &step_span.current(), "actor.perception",
                    kind = "frame", episode = h.episode, step = h.step, view = h.view);
                match traced_blocking(NAME, span, move || process(&st, frame)).await {
                    Ok(Some(ev)) => {
                        if inbox.send(ev).is_err() {
                            return;
                        }
                    }
                    Ok(None) => {}
                    Err(e) => {
                        let _ = inbox.send(DriverEvent::Failed(e));
                        return;
                    }
                }
            }
        }));
    }
}

impl Handler<PlanHop> for PerceptionActor {
    type Result = ResponseFuture<Result<Option<Hop>, ActorError>>;

    fn handle(&mut self, msg: PlanHop, _ctx: &mut Context<Self>) -> Self::Result {
        let state = self.state.clone();
        let span = tracing::info_span!(parent: &msg.parent, "actor.perception", kind = "plan_hop",
            step = msg.step);
        Box::pin(traced_blocking(NAME, span, move || {
            let st = lock(&state);
            let Some(pg) = &st.planning else {
                return Ok(None);
            };
            let Ok(field) = pg.distances_from(&msg.from) else {
                return Ok(None);
            };
            let goal = match msg.target {
                PlanTarget::Point(p) => Some(p),
                PlanTarget::Object(i) => st.memory.objects().get(&i).and_then(|o| {
                    pg.observe_point(&field, &o.center(), st.cfg.map.planning.observe_distance_m)
                }),
            };
            let Some(goal) = goal else {
                return Ok(None);
            };
            let Some(cell) = pg.snap(&goal) else {
                return Ok(None);
            };
            let Ok(path) = pg.path_in(&field, &msg.from, cell) else {
                return Ok(None);
            };
            Ok(Some(Hop {
                to: path.step_target(msg.max_hop_m),
                remaining_m: path.length_m,
                goal,
            }))
        }))
    }
}

impl Handler<Moved> for PerceptionActor {
    type Result = ResponseFuture<Result<usize, ActorError>>;

    fn handle(&mut self, msg: Moved, _ctx: &mut Context<Self>) -> Self::Result {
        let state = self.state.clone();
        let span = tracing::info_span!(parent: &msg.parent, "actor.perception", kind = "moved");
        Box::pin(traced_blocking(NAME, span, move || {
            let mut st = lock(&state);
            st.map.mark_explored_near(&msg.position);
            Ok(st.heap_bytes())
        }))
    }
}

impl Handler<Stop> for PerceptionActor {
    type Result = ();

    fn handle(&mut self, _msg: Stop, ctx: &mut Context<Self>) {
        ctx.stop();
    }
}

/// The pixels of `plane` (rows of `width`) at every `stride`-th column of every `stride`-th row
/// (from the first), row by row; a partial last row counts as a row. At stride 1 (or 0) that
/// is the plane itself, borrowed rather than copied.
fn every_nth(plane: &[u32], width: usize, stride: usize) -> std::borrow::Cow<'_, [u32]> {
    if stride <= 1 {
        return std::borrow::Cow::Borrowed(plane);
    }
    let rows = plane.chunks(width.max(1)).step_by(stride);
    let mut out = Vec::with_capacity(plane.len() / (stride * stride) + width);
    for row in rows {
        let n = row.len().div_ceil(stride);
        out.extend((0..n).map(|i| row[i * stride]));
    }
    std::borrow::Cow::Owned(out)
}

#[cfg(test)]
mod tests {
    use super::every_nth;

    proptest::proptest! {
        /// The same pixels as stepping over the rows and then over each row.
        #[test]
        fn every_nth_steps_rows_then_columns(
            plane in proptest::collection::vec(0u32..9, 0..400),
            width in 1usize..30,
            stride in 1usize..6,
        ) {
            let plainly: Vec<u32> = plane
                .chunks(width)
                .step_by(stride)
                .flat_map(|row| row.iter().step_by(stride).copied())
                .collect();
            proptest::prop_assert_eq!(&*every_nth(&plane, width, stride), &plainly[..]);
        }
    }
}
