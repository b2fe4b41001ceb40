//! The episode's actor graph: its iceoryx2 channels on the process's node and its actors,
//! spread over the arbiters, and how they are stopped.

use super::EpisodeContext;
use crate::actors::StepSpan;
use crate::actors::agent::{AgentActors, AgentSetup};
use crate::actors::env::EnvActor;
use crate::actors::frontiers::FrontierActor;
use crate::actors::perception::PerceptionActor;
use crate::actors::vlm::VlmCaller;
use crate::messages::{DriverEvent, Stop};
use crate::spec::EpisodeSpec;
use crate::supervise::{ActorError, FaultPlan, blocking};
use crate::transport::{BlobPublisher, BlobSubscriber, FramePublisher, FrameSubscriber};
use crate::wire::OccupancyHeader;
use actix::prelude::*;
use scope_core::config::Schedule;
use scope_core::world::World;
use scope_vlm::Sampling;
use std::sync::Arc;
use tokio::sync::mpsc::{UnboundedReceiver, unbounded_channel};

pub(super) struct Actors {
    pub(super) env: Addr<EnvActor>,
    pub(super) perception: Addr<PerceptionActor>,
    pub(super) frontiers: Addr<FrontierActor>,
    /// Graph memory, the potential estimator, the policy and the validator.
    pub(super) agent: AgentActors,
    /// The current step, for the stream loops of perception and frontiers.
    pub(super) step_span: StepSpan,
}

impl Actors {
    pub(super) fn stop(&self) {
        self.env.do_send(Stop);
        self.perception.do_send(Stop);
        self.frontiers.do_send(Stop);
        self.agent.stop();
    }
}

fn transport_err(e: impl std::fmt::Display) -> ActorError {
    ActorError::Transport {
        actor: "driver",
        message: e.to_string(),
    }
}

/// A stable 64-bit hash of an episode id (FNV-1a), for per-episode seeds.
fn id_hash(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// The episode's three iceoryx2 channels: views to perception, frontier snapshots and
/// occupancy grids to the frontier actor.
pub(super) struct Channels {
    frames: (FramePublisher, FrameSubscriber),
    snapshots: (FramePublisher, FrameSubscriber),
    grids: (
        BlobPublisher<OccupancyHeader>,
        BlobSubscriber<OccupancyHeader>,
    ),
}

/// Opens the episode's channels on the process's node, on tokio's blocking pool: iceoryx2
/// writes and syncs each service's files (two `fsync`s a service, six services), which would
/// otherwise hold an async worker, and every episode starting beside it, for that long.
///
/// # Errors
/// [`ActorError::Transport`] when a channel cannot be opened, [`ActorError::Panicked`] when
/// the opening panicked.
pub(super) async fn open_channels(
    index: u32,
    ctx: &EpisodeContext,
) -> Result<Channels, ActorError> {
    let node = ctx.node.clone();
    let cfg = ctx.cfg.clone();
    blocking("driver", move || {
        let tc = &cfg.runtime.transport;
        let (w, h) = (cfg.agent.image_width, cfg.agent.image_height);
        let snap = cfg.map.frontier.snapshot_size_px;
        Ok(Channels {
            frames: node
                .frame_channel(&format!("ep{index}-frames"), w, h, tc)
                .map_err(transport_err)?,
            snapshots: node
                .frame_channel(&format!("ep{index}-snapshots"), snap, snap, tc)
                .map_err(transport_err)?,
            // Grids: one byte per cell; the map may grow to the configured maximum extent.
            grids: node
                .blob_channel::<OccupancyHeader>(
                    &format!("ep{index}-grids"),
                    tc.max_grid_cells as usize,
                    tc,
                )
                .map_err(transport_err)?,
        })
    })
    .await
}

/// Starts the episode's actors on `channels`, spread over the arbiters.
///
/// # Errors
/// What constructing the perception actor returns ([`PerceptionActor::new`]).
pub(super) fn start_actors(
    spec: &EpisodeSpec,
    world: &Arc<dyn World>,
    ctx: &EpisodeContext,
    fault: &FaultPlan,
    channels: Channels,
) -> Result<(Actors, UnboundedReceiver<DriverEvent>), ActorError> {
    let cfg = &ctx.cfg;
    let i = spec.index;
    let snap = cfg.map.frontier.snapshot_size_px;
    let Channels {
        frames: (frames_pub, frames_sub),
        snapshots: (snaps_pub, snaps_sub),
        grids: (grids_pub, grids_sub),
    } = channels;
    let (tx, rx) = unbounded_channel();
    let arb = |k: usize| ctx.arbiters[(i as usize * 7 + k) % ctx.arbiters.len()].clone();
    let seed = ctx.seed ^ id_hash(&spec.id);
    let step_span = StepSpan::default();
    let perception = PerceptionActor::new(
        i,
        seed,
        cfg.clone(),
        world.clone(),
        spec.start.position,
        frames_sub,
        grids_pub,
        tx.clone(),
        fault.clone(),
        step_span.clone(),
    )?;
    let env = EnvActor::new(
        i,
        world.clone(),
        frames_pub,
        snaps_pub,
        snap,
        cfg.agent.hfov_deg,
        cfg.vlm.image_size,
        fault.clone(),
    );
    let frontiers = FrontierActor::new(
        i,
        seed,
        cfg.clone(),
        world.clone(),
        grids_sub,
        snaps_sub,
        tx,
        fault.clone(),
        step_span.clone(),
    );
    let env = EnvActor::start_in_arbiter(&arb(0), move |_| env);
    let agent = AgentActors::start(
        AgentSetup {
            method: cfg.method.clone(),
            prompts: ctx.prompts.clone(),
            sampling: Sampling::navigation(&cfg.vlm),
            caller: VlmCaller::new(ctx.gateway.clone(), fault.clone(), ctx.progress.clone()),
            render: env.clone().recipient(),
            serial: cfg.runtime.schedule == Schedule::Serial,
        },
        // The four share one arbiter: their messages to each other stay on one thread.
        |_| arb(3),
    );
    let actors = Actors {
        env,
        perception: PerceptionActor::start_in_arbiter(&arb(1), move |_| perception),
        frontiers: FrontierActor::start_in_arbiter(&arb(2), move |_| frontiers),
        agent,
        step_span,
    };
    Ok((actors, rx))
}
