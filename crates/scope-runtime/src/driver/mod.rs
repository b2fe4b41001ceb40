//! The episode driver: one per episode. It builds the episode's actor graph (channels on the
//! process's iceoryx2 node, actors spread over the arbiters), runs the subtask state machine —
//! observe, decide (the agent's actors do: [`crate::actors::agent::AgentActors::decide`]; the
//! driver hands them the step's inputs and records the calls), move — checks success
//! against the ground truth, and records everything. It then stops the actors, which drops the
//! episode's iceoryx2 ports.
//!
//! Tracing: `episode` ⊃ `subtask` ⊃ `step` info spans; every message to an actor carries the
//! current span so the actors' `actor.*` spans (and the gateway's `vlm.call`) nest under the
//! step that caused them. Metrics: `scope_steps_total` (one per step taken) and
//! `scope_subtasks_total{goal_type, success=true|false|none}` (one per finished subtask).

mod observe;
mod record;
mod setup;
mod sight;
mod step;
mod subtask;

#[cfg(test)]
mod tests;

pub use observe::view_offsets;

use crate::messages::DriverEvent;
use crate::record::{EpisodeRecord, EpisodeStatus, ExchangeRecord, SubtaskRecord, VlmUsage};
use crate::spec::EpisodeSpec;
use crate::supervise::{ActorError, FaultPlan};
use crate::transport::TransportNode;
use actix::prelude::*;
use scope_agent::step::CallId;
use scope_core::Point3;
use scope_core::config::ScopeConfig;
use scope_core::world::World;
use scope_map::FrontierId;
use scope_vlm::prompt::PromptSet;
use scope_vlm::{CallKind, Gateway};
use setup::{Actors, open_channels, start_actors};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::mpsc::UnboundedReceiver;
use tracing::Instrument as _;

/// What the driver reports while it runs (progress bars, dashboards).
#[derive(Clone, Debug)]
pub enum ProgressEvent<'a> {
    /// An episode started.
    EpisodeStarted {
        /// Queue index.
        index: u32,
    },
    /// A step was taken.
    Step {
        /// Queue index.
        index: u32,
    },
    /// A VLM call went out.
    CallStarted(CallKind),
    /// A VLM call came back.
    CallFinished {
        /// Kind.
        kind: CallKind,
        /// Prompt + completion tokens.
        tokens: u64,
        /// Cost (USD).
        cost_usd: f64,
        /// Latency of the call, retries included (seconds).
        latency_s: f64,
        /// Whether it failed for good.
        failed: bool,
    },
    /// A subtask ended.
    SubtaskFinished(&'a SubtaskRecord),
    /// The live map after a step (`runtime.live_map` only).
    Map(Arc<crate::live::LiveMap>),
    /// What the agent saw and asked at a step (the dashboard's episode view).
    Sight(Arc<crate::live::StepSight>),
    /// An image the episode's record will keep (`runtime.transcript_images`), the first time
    /// the episode names it: a cluster worker sends it ahead of the episode's result.
    Image {
        /// Queue index.
        index: u32,
        /// The encoded file.
        image: Arc<scope_vlm::encode::EncodedImage>,
    },
}

/// A sink for [`ProgressEvent`]s.
pub trait Progress: Send + Sync + std::fmt::Debug {
    /// Called for each event (must be cheap; called from the drivers' tasks).
    fn event(&self, event: ProgressEvent<'_>);
}

/// A sink that ignores everything.
#[derive(Debug, Default)]
pub struct NoProgress;

impl Progress for NoProgress {
    fn event(&self, _event: ProgressEvent<'_>) {}
}

/// Two sinks fed the same events, in order.
#[derive(Debug)]
pub struct BothProgress(pub Arc<dyn Progress>, pub Arc<dyn Progress>);

impl Progress for BothProgress {
    fn event(&self, event: ProgressEvent<'_>) {
        self.0.event(event.clone());
        self.1.event(event);
    }
}

/// What every episode of a run shares.
#[derive(Clone, Debug)]
pub struct EpisodeContext {
    /// The resolved configuration.
    pub cfg: Arc<ScopeConfig>,
    /// The prompt templates.
    pub prompts: Arc<PromptSet>,
    /// The process-wide VLM gateway.
    pub gateway: Arc<Gateway>,
    /// The process's iceoryx2 node.
    pub node: Arc<TransportNode>,
    /// The arbiters actors are spread over.
    pub arbiters: Arc<Vec<ArbiterHandle>>,
    /// The run seed (mixed into per-episode randomness).
    pub seed: u64,
    /// Progress sink.
    pub progress: Arc<dyn Progress>,
}

/// Runs one episode to its end and returns its record; an actor failure or panic ends the
/// episode as [`EpisodeStatus::Failed`] with the reason, keeping the subtasks already done.
///
/// The world is acquired from the spec's [`scope_core::world::WorldSource`] first (on the
/// blocking pool: a bridge may have to start or load its scene) and released at the end; a
/// world that cannot be acquired fails the episode with the reason, and a world whose failure
/// ended the episode ([`ActorError::World`]) is released as unhealthy, so its source replaces
/// it rather than lending it to the next episode.
pub async fn run_episode(mut spec: EpisodeSpec, ctx: EpisodeContext) -> EpisodeRecord {
    let started = std::time::Instant::now();
    let fault = FaultPlan::for_episode(&ctx.cfg.runtime.fault, spec.index);
    ctx.progress
        .event(ProgressEvent::EpisodeStarted { index: spec.index });
    let mut record = EpisodeRecord::empty(
        spec.index,
        &spec.id,
        &spec.scene,
        spec.benchmark,
        EpisodeStatus::Finished,
    );
    let span = tracing::info_span!("episode", index = spec.index, id = %spec.id);
    let world = match acquire_world(&mut spec).instrument(span.clone()).await {
        Ok(w) => w,
        Err(e) => {
            tracing::warn!(episode = spec.index, error = %e, "episode has no world");
            record.status = EpisodeStatus::Failed(e.to_string());
            record.wall_s = started.elapsed().as_secs_f64();
            return record;
        }
    };
    let mut world_healthy = true;
    let setup = std::time::Instant::now();
    let actors = open_channels(spec.index, &ctx)
        .await
        .and_then(|channels| start_actors(&spec, &world, &ctx, &fault, channels));
    match actors {
        Err(e) => record.status = EpisodeStatus::Failed(e.to_string()),
        Ok((actors, inbox)) => {
            tracing::debug!(
                episode = spec.index,
                setup_ms = setup.elapsed().as_secs_f64() * 1e3,
                since_start_ms = started.elapsed().as_secs_f64() * 1e3,
                "episode actors started"
            );
            let mut d = Driver {
                spec: &spec,
                ctx: &ctx,
                actors: &actors,
                inbox,
                pos: spec.start.position,
                yaw: spec.start.yaw_rad,
                step: 0,
                given_up: BTreeSet::new(),
                fault,
                map_bytes: 0,
                exchanges: Vec::new(),
                usage: VlmUsage::default(),
                area_m2: world.navigable_area_m2(),
                subtask: 0,
                images: BTreeMap::new(),
                views: Vec::new(),
            };
            let result = d.run(&mut record).instrument(span).await;
            record.map_bytes = d.map_bytes;
            d.finish_views().await;
            record.views = std::mem::take(&mut d.views)
                .into_iter()
                .map(|(v, _)| v)
                .collect();
            record.images = std::mem::take(&mut d.images).into_values().collect();
            let mut log = std::mem::take(&mut d.exchanges);
            log.sort_by_key(|(k, _)| *k);
            record.exchanges = log
                .into_iter()
                .enumerate()
                .map(|(i, (_, mut x))| {
                    x.seq = i as u32;
                    x
                })
                .collect();
            if let Err(e) = result {
                tracing::warn!(episode = spec.index, error = %e, "episode failed");
                world_healthy = !matches!(e, ActorError::World { .. });
                record.status = EpisodeStatus::Failed(e.to_string());
            }
            actors.stop();
        }
    }
    let source = spec.world.clone();
    if let Err(e) = tokio::task::spawn_blocking(move || source.release(world, world_healthy)).await
    {
        tracing::warn!(episode = spec.index, error = %e, "releasing the world panicked");
    }
    record.steps = record.subtasks.iter().map(|s| s.steps).sum();
    record.wall_s = started.elapsed().as_secs_f64();
    record
}

/// The episode's world from its source, with what depends on it filled into `spec`; both on
/// the blocking pool.
async fn acquire_world(spec: &mut EpisodeSpec) -> Result<Arc<dyn World>, ActorError> {
    let source = spec.world.clone();
    let mut bound = spec.clone();
    let world_err = |message: String| ActorError::World {
        actor: "driver",
        message,
    };
    let (world, bound) = tokio::task::spawn_blocking(move || {
        let world = source.acquire()?;
        bound.bind_world(world.as_ref());
        Ok::<_, scope_core::world::WorldError>((world, bound))
    })
    .await
    .map_err(|e| {
        world_err(format!(
            "acquiring the world of scene {} panicked: {e}",
            spec.scene
        ))
    })?
    .map_err(|e| world_err(format!("cannot get the world of scene {}: {e}", spec.scene)))?;
    *spec = bound;
    Ok(world)
}

struct Driver<'a> {
    spec: &'a EpisodeSpec,
    ctx: &'a EpisodeContext,
    actors: &'a Actors,
    inbox: UnboundedReceiver<DriverEvent>,
    pos: Point3,
    yaw: f32,
    step: u32,
    given_up: BTreeSet<FrontierId>,
    fault: FaultPlan,
    map_bytes: usize,
    /// VLM exchanges keyed by (step, call id) — the step's canonical order — numbered when
    /// the episode ends.
    exchanges: Vec<((u32, CallId), ExchangeRecord)>,
    usage: VlmUsage,
    /// Navigable floor area of the episode's world (m²), for GOAT step budgets.
    area_m2: f32,
    /// The subtask being run.
    subtask: u32,
    /// The images exchanges and step views name, by hash (`runtime.transcript_images`).
    images: BTreeMap<String, Arc<scope_vlm::encode::EncodedImage>>,
    /// Every step's view, with the encoding of its images while it runs on the background pool.
    views: Vec<(crate::record::StepView, Option<sight::PendingImages>)>,
}

impl Driver<'_> {
    fn cfg(&self) -> &ScopeConfig {
        &self.ctx.cfg
    }

    async fn next_event(&mut self, what: &str) -> Result<DriverEvent, ActorError> {
        let secs = self.cfg().runtime.event_timeout_s;
        match tokio::time::timeout(Duration::from_secs_f64(secs), self.inbox.recv()).await {
            Ok(Some(DriverEvent::Failed(e))) => Err(e),
            Ok(Some(ev)) => Ok(ev),
            Ok(None) => Err(ActorError::Gone {
                actor: "perception",
                message: "the episode's event stream closed".into(),
            }),
            Err(_) => Err(ActorError::Timeout {
                what: what.to_owned(),
                seconds: secs,
            }),
        }
    }

    /// The first failure an actor's stream loop has already reported, if any.
    fn root_cause(&mut self) -> Option<ActorError> {
        while let Ok(ev) = self.inbox.try_recv() {
            if let DriverEvent::Failed(e) = ev {
                return Some(e);
            }
        }
        None
    }

    async fn run(&mut self, record: &mut EpisodeRecord) -> Result<(), ActorError> {
        for sub in &self.spec.subtasks {
            self.subtask = sub.index as u32;
            let span = tracing::info_span!("subtask", index = sub.index, kind = sub.kind.as_str());
            let task = self.task_of(sub, &span);
            let rec = self.run_subtask(sub, task).instrument(span).await?;
            let success = match rec.success {
                Some(true) => "true",
                Some(false) => "false",
                None => "none",
            };
            metrics::counter!(
                "scope_subtasks_total",
                "goal_type" => rec.goal_type.as_str(),
                "success" => success
            )
            .increment(1);
            self.ctx
                .progress
                .event(ProgressEvent::SubtaskFinished(&rec));
            record.subtasks.push(rec);
        }
        Ok(())
    }
}
