//! The Env actor: the simulator. It renders the step's views straight into loaned iceoryx2
//! samples of the frame channel (no copy on the path), frontier snapshots into the snapshot
//! channel, goal pictures, and moves the agent. A world that holds its frames in memory of its
//! own (the habitat-sim bridge's shared-memory samples, [`World::render_held`]) lends each one
//! out, and the box travels the same channel to perception: still no copy. Rendering runs on the blocking pool (the
//! renderer itself fans out over rayon), never on the actor's arbiter thread. Each handler runs
//! in an `actor.env` span under the driver's span carried in the message.

use crate::actors::traced_blocking;
use crate::images::{ImageRole, image_id, vlm_image};
use crate::messages::{Geodesic, Move, Observe, RenderFrontier, RenderGoal, Stop};
use crate::supervise::{ActorError, FaultPlan};
use crate::transport::{FrameHeader, FramePublisher};
use actix::prelude::*;
use scope_core::PinholeIntrinsics;
use scope_core::phase::phase;
use scope_core::world::{HeldFrame as _, MoveOutcome, OwnedFrame, World, WorldError};
use scope_vlm::Image;
use std::sync::{Arc, Mutex};
use tracing::Instrument as _;

const NAME: &str = "env";

/// The Env actor of one episode.
#[derive(Debug)]
pub struct EnvActor {
    episode: u32,
    world: Arc<dyn World>,
    frames: Arc<Mutex<FramePublisher>>,
    snapshots: Arc<Mutex<FramePublisher>>,
    snapshot_size: u32,
    hfov_deg: f32,
    vlm_image_size: u32,
    seq: u64,
    fault: FaultPlan,
}

impl EnvActor {
    /// An Env actor over `world` publishing on `frames` and `snapshots`.
    #[allow(clippy::too_many_arguments)] // the actor's whole configuration, built once
    pub fn new(
        episode: u32,
        world: Arc<dyn World>,
        frames: FramePublisher,
        snapshots: FramePublisher,
        snapshot_size: u32,
        hfov_deg: f32,
        vlm_image_size: u32,
        fault: FaultPlan,
    ) -> Self {
        Self {
            episode,
            world,
            frames: Arc::new(Mutex::new(frames)),
            snapshots: Arc::new(Mutex::new(snapshots)),
            snapshot_size,
            hfov_deg,
            vlm_image_size,
            seq: 0,
            fault,
        }
    }
}

impl Actor for EnvActor {
    type Context = Context<Self>;
}

fn transport(e: impl std::fmt::Display) -> ActorError {
    ActorError::Transport {
        actor: NAME,
        message: e.to_string(),
    }
}

fn world_err(e: impl std::fmt::Display) -> ActorError {
    ActorError::World {
        actor: NAME,
        message: e.to_string(),
    }
}

/// Renders one view and sends it: the frame the world holds when it holds its frames, else
/// rendered into a loaned sample.
fn render_into_sample(
    world: &dyn World,
    publisher: &Mutex<FramePublisher>,
    header: FrameHeader,
) -> Result<(), ActorError> {
    let publisher = publisher.lock().unwrap_or_else(|e| e.into_inner());
    let pose = header.pose();
    let k = header.intrinsics();
    if let Some(held) = phase("render", || world.render_held(&pose, &k)).map_err(world_err)? {
        return publisher.send_held(header, held).map_err(transport);
    }
    let mut loan = publisher.loan(header).map_err(transport)?;
    phase("render", || world.render(&pose, &k, loan.buffers())).map_err(world_err)?;
    loan.send().map_err(transport)
}

impl Handler<Observe> for EnvActor {
    type Result = ResponseFuture<Result<(), ActorError>>;

    fn handle(&mut self, msg: Observe, _ctx: &mut Context<Self>) -> Self::Result {
        let world = self.world.clone();
        let frames = self.frames.clone();
        let (episode, fault) = (self.episode, self.fault.clone());
        let first = self.seq;
        self.seq += msg.poses.len() as u64;
        let span = tracing::info_span!(parent: &msg.parent, "actor.env", kind = "observe",
            episode, step = msg.step, views = msg.poses.len());
        Box::pin(traced_blocking(NAME, span, move || {
            fault.check(NAME, msg.step);
            let n = msg.poses.len() as u32;
            for (i, pose) in msg.poses.iter().enumerate() {
                let h = FrameHeader::new(
                    first + i as u64,
                    episode,
                    msg.step,
                    i as u32,
                    n,
                    pose,
                    &msg.intrinsics,
                );
                render_into_sample(world.as_ref(), &frames, h)?;
            }
            Ok(())
        }))
    }
}

impl Handler<RenderFrontier> for EnvActor {
    type Result = ResponseFuture<Result<(), ActorError>>;

    fn handle(&mut self, msg: RenderFrontier, _ctx: &mut Context<Self>) -> Self::Result {
        let world = self.world.clone();
        let snaps = self.snapshots.clone();
        let episode = self.episode;
        let size = self.snapshot_size;
        let hfov = self.hfov_deg;
        let seq = self.seq;
        self.seq += 1;
        let span = tracing::info_span!(parent: &msg.parent, "actor.env", kind = "render_frontier",
            episode, step = msg.step, frontier = msg.frontier.0);
        Box::pin(traced_blocking(NAME, span, move || {
            let k = PinholeIntrinsics::from_hfov(size, size, hfov).map_err(world_err)?;
            let h = FrameHeader::new(seq, episode, msg.step, msg.frontier.0, 1, &msg.pose, &k);
            render_into_sample(world.as_ref(), &snaps, h)
        }))
    }
}

impl Handler<RenderGoal> for EnvActor {
    type Result = ResponseFuture<Result<Arc<Image>, ActorError>>;

    fn handle(&mut self, msg: RenderGoal, _ctx: &mut Context<Self>) -> Self::Result {
        let world = self.world.clone();
        let id = image_id(self.episode, ImageRole::Goal(msg.subtask));
        let size = self.vlm_image_size;
        let span = tracing::info_span!(parent: &msg.parent, "actor.env", kind = "render_goal",
            episode = self.episode, subtask = msg.subtask);
        Box::pin(traced_blocking(NAME, span, move || {
            let g = &msg.goal;
            let k =
                PinholeIntrinsics::from_hfov(g.width, g.height, g.hfov_deg).map_err(world_err)?;
            let pose = scope_core::Pose::from_parts(
                nalgebra::Translation3::new(g.position.x, g.position.y, g.position.z),
                g.rotation,
            );
            let xz = [g.position.x, g.position.z];
            let img = match world.render_held(&pose, &k).map_err(world_err)? {
                Some(held) => vlm_image(id, &held.view(), size, world.as_ref(), xz),
                None => {
                    let mut frame = OwnedFrame::zeroed(&k);
                    world
                        .render(&pose, &k, frame.buffers())
                        .map_err(world_err)?;
                    vlm_image(id, &frame.view(), size, world.as_ref(), xz)
                }
            }
            .map_err(world_err)?;
            Ok(Arc::new(img))
        }))
    }
}

impl Handler<Move> for EnvActor {
    type Result = ResponseFuture<Result<MoveOutcome, ActorError>>;

    fn handle(&mut self, msg: Move, _ctx: &mut Context<Self>) -> Self::Result {
        let world = self.world.clone();
        let span = tracing::info_span!(parent: &msg.parent, "actor.env", kind = "move",
            episode = self.episode, step = msg.step);
        Box::pin(traced_blocking(NAME, span, move || {
            world
                .move_towards(&msg.from, &msg.to, msg.max_hop_m)
                .map_err(world_err)
        }))
    }
}

impl Handler<Geodesic> for EnvActor {
    type Result = ResponseFuture<Result<Option<f32>, ActorError>>;

    fn handle(&mut self, msg: Geodesic, _ctx: &mut Context<Self>) -> Self::Result {
        let world = self.world.clone();
        let span = tracing::info_span!(parent: &msg.parent, "actor.env", kind = "geodesic",
            episode = self.episode, targets = msg.targets.len(), later = msg.later);
        let later = msg.later;
        let work = move || {
            if msg.targets.is_empty() {
                return Ok(None);
            }
            match world.geodesic_distance(&msg.from, &msg.targets) {
                Ok(d) => Ok(Some(d)),
                Err(WorldError::Unreachable | WorldError::OffMap { .. }) => Ok(None),
                Err(e) => Err(world_err(e)),
            }
        };
        if !later {
            return Box::pin(traced_blocking(NAME, span, work));
        }
        Box::pin(
            async move {
                crate::background::run(work).await.unwrap_or_else(|p| {
                    Err(ActorError::Panicked {
                        actor: NAME,
                        message: crate::supervise::panic_message(&*p),
                    })
                })
            }
            .instrument(span),
        )
    }
}

impl Handler<Stop> for EnvActor {
    type Result = ();

    fn handle(&mut self, _msg: Stop, ctx: &mut Context<Self>) {
        ctx.stop();
    }
}
