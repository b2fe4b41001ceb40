//! The episode driver: one per episode. It builds the episode's actor graph (channels on the
//! process's iceoryx2 node, actors spread over the arbiters), runs the subtask state machine —
//! observe, decide (the sans-IO [`Agent`] says what it needs; the driver dispatches renders and
//! VLM calls to the actors, all at once or one at a time by schedule), move — checks success
//! against the ground truth, and records everything. It then stops the actors, which drops the
//! episode's iceoryx2 ports.
//!
//! Tracing: `episode` ⊃ `subtask` ⊃ `step` info spans; every message to an actor carries the
//! current span so the actors' `actor.*` spans (and the gateway's `vlm.call`) nest under the
//! step that caused them. Metrics: `scope_steps_total` (one per step taken) and
//! `scope_subtasks_total{goal_type, success=true|false|none}` (one per finished subtask).

use crate::actors::StepSpan;
use crate::actors::env::EnvActor;
use crate::actors::frontiers::FrontierActor;
use crate::actors::perception::PerceptionActor;
use crate::actors::vlm::{PolicyActor, PotentialEstimator, ValidatorActor};
use crate::messages::{
    Ask, CallOutcome, DriverEvent, FrontierInfo, Geodesic, Hop, Move, Moved, Observe, PlanHop,
    PlanTarget, RenderFrontier, RenderGoal, Stop,
};
use crate::record::{
    DecisionRow, EpisodeRecord, EpisodeStatus, ExchangeRecord, SubtaskEnd, SubtaskRecord, VlmUsage,
};
use crate::spec::{EpisodeSpec, SubtaskGoal, SubtaskSpec};
use crate::supervise::{ActorError, FaultPlan, guarded};
use crate::transport::TransportNode;
use actix::prelude::*;
use futures_util::stream::{FuturesUnordered, StreamExt as _};
use scope_agent::policy::{FrontierInput, MemorySnapshot};
use scope_agent::step::{
    Agent, CallId, EndReason, EqaTask, Need, RecordedChoice, StepInput, StepOutcome, StepReport,
    Task,
};
use scope_core::config::{Schedule, ScopeConfig};
use scope_core::frame::{AgentState, yaw_towards};
use scope_core::{InstanceId, PinholeIntrinsics, Point3};
use scope_map::FrontierId;
use scope_vlm::prompt::{Goal, PromptSet};
use scope_vlm::request::GoalKind;
use scope_vlm::{CallKind, Gateway, Image, Sampling};
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::mpsc::{UnboundedReceiver, unbounded_channel};
use tracing::Instrument as _;

/// What the driver reports while it runs (progress bars, dashboards).
#[derive(Debug)]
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

struct Actors {
    env: Addr<EnvActor>,
    perception: Addr<PerceptionActor>,
    frontiers: Addr<FrontierActor>,
    potential: Addr<PotentialEstimator>,
    policy: Addr<PolicyActor>,
    validator: Addr<ValidatorActor>,
    /// The current step, for the stream loops of perception and frontiers.
    step_span: StepSpan,
}

impl Actors {
    fn stop(&self) {
        self.env.do_send(Stop);
        self.perception.do_send(Stop);
        self.frontiers.do_send(Stop);
        self.potential.do_send(Stop);
        self.policy.do_send(Stop);
        self.validator.do_send(Stop);
    }
}

fn transport_err(e: impl std::fmt::Display) -> ActorError {
    ActorError::Transport {
        actor: "driver",
        message: e.to_string(),
    }
}

fn gone(actor: &'static str) -> impl FnOnce(MailboxError) -> ActorError {
    move |e| ActorError::Gone {
        actor,
        message: e.to_string(),
    }
}

/// A stable 64-bit hash of an episode id (FNV-1a), for per-episode seeds.
fn id_hash(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Camera yaw offsets (radians) of `n` views `spacing_deg` apart centred on the heading, in
/// integration order: the side views from left to right, the forward view last.
pub fn view_offsets(n: u32, spacing_deg: f32) -> Vec<f32> {
    let half = (n.saturating_sub(1) / 2) as i32;
    let mut out: Vec<f32> = (-half..=half)
        .filter(|i| *i != 0)
        .map(|i| (i as f32 * spacing_deg).to_radians())
        .collect();
    if n.is_multiple_of(2) && n > 0 {
        out.push(((half + 1) as f32 * spacing_deg).to_radians());
    }
    out.push(0.0);
    out
}

fn start_actors(
    spec: &EpisodeSpec,
    ctx: &EpisodeContext,
    fault: &FaultPlan,
) -> Result<(Actors, UnboundedReceiver<DriverEvent>), ActorError> {
    let cfg = &ctx.cfg;
    let tc = &cfg.runtime.transport;
    let i = spec.index;
    let (w, h) = (cfg.agent.image_width, cfg.agent.image_height);
    let snap = cfg.map.frontier.snapshot_size_px;
    let (frames_pub, frames_sub) = ctx
        .node
        .frame_channel(&format!("ep{i}-frames"), w, h, tc)
        .map_err(transport_err)?;
    let (snaps_pub, snaps_sub) = ctx
        .node
        .frame_channel(&format!("ep{i}-snapshots"), snap, snap, tc)
        .map_err(transport_err)?;
    // Grids: one byte per cell; the map may grow to the configured maximum extent.
    let max_cells = tc.max_grid_cells as usize;
    let (grids_pub, grids_sub) = ctx
        .node
        .blob_channel::<crate::wire::OccupancyHeader>(&format!("ep{i}-grids"), max_cells, tc)
        .map_err(transport_err)?;
    let (tx, rx) = unbounded_channel();
    let arb = |k: usize| ctx.arbiters[(i as usize * 6 + k) % ctx.arbiters.len()].clone();
    let seed = ctx.seed ^ id_hash(&spec.id);
    let step_span = StepSpan::default();
    let perception = PerceptionActor::new(
        i,
        seed,
        cfg.clone(),
        spec.world.clone(),
        spec.start.position,
        frames_sub,
        grids_pub,
        tx.clone(),
        fault.clone(),
        step_span.clone(),
    )?;
    let env = EnvActor::new(
        i,
        spec.world.clone(),
        frames_pub,
        snaps_pub,
        snap,
        cfg.agent.hfov_deg,
        cfg.vlm.image_size,
        fault.clone(),
    );
    let frontiers = FrontierActor::new(
        i,
        cfg.clone(),
        spec.world.clone(),
        grids_sub,
        snaps_sub,
        tx,
        fault.clone(),
        step_span.clone(),
    );
    let g = ctx.gateway.clone();
    let actors = Actors {
        env: EnvActor::start_in_arbiter(&arb(0), move |_| env),
        perception: PerceptionActor::start_in_arbiter(&arb(1), move |_| perception),
        frontiers: FrontierActor::start_in_arbiter(&arb(2), move |_| frontiers),
        potential: {
            let (g, f) = (g.clone(), fault.clone());
            PotentialEstimator::start_in_arbiter(&arb(3), move |_| PotentialEstimator::new(g, f))
        },
        policy: {
            let (g, f) = (g.clone(), fault.clone());
            PolicyActor::start_in_arbiter(&arb(4), move |_| PolicyActor::new(g, f))
        },
        validator: {
            let f = fault.clone();
            ValidatorActor::start_in_arbiter(&arb(5), move |_| ValidatorActor::new(g, f))
        },
        step_span,
    };
    Ok((actors, rx))
}

/// Runs one episode to its end and returns its record; an actor failure or panic ends the
/// episode as [`EpisodeStatus::Failed`] with the reason, keeping the subtasks already done.
pub async fn run_episode(spec: EpisodeSpec, ctx: EpisodeContext) -> EpisodeRecord {
    let started = std::time::Instant::now();
    let fault = FaultPlan::for_episode(&ctx.cfg.runtime.fault, spec.index);
    ctx.progress
        .event(ProgressEvent::EpisodeStarted { index: spec.index });
    let mut record = EpisodeRecord {
        index: spec.index,
        id: spec.id.clone(),
        scene: spec.scene.clone(),
        benchmark: spec.benchmark,
        status: EpisodeStatus::Finished,
        subtasks: Vec::new(),
        steps: 0,
        wall_s: 0.0,
        map_bytes: 0,
        exchanges: Vec::new(),
    };
    let span = tracing::info_span!("episode", index = spec.index, id = %spec.id);
    match start_actors(&spec, &ctx, &fault) {
        Err(e) => record.status = EpisodeStatus::Failed(e.to_string()),
        Ok((actors, inbox)) => {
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
            };
            let result = d.run(&mut record).instrument(span).await;
            record.map_bytes = d.map_bytes;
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
                record.status = EpisodeStatus::Failed(e.to_string());
            }
            actors.stop();
        }
    }
    record.steps = record.subtasks.iter().map(|s| s.steps).sum();
    record.wall_s = started.elapsed().as_secs_f64();
    record
}

type Completion = Pin<Box<dyn Future<Output = Done> + Send>>;

enum Done {
    Vlm(CallId, CallOutcome, Vec<String>),
    Rendered(CallId, FrontierId, Result<(), ActorError>),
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
    /// VLM exchanges keyed by (step, call id), numbered when the episode ends.
    exchanges: Vec<((u32, u64), ExchangeRecord)>,
    usage: VlmUsage,
}

struct Observation {
    snapshots: Vec<MemorySnapshot>,
    forward: Option<Arc<Image>>,
    frontiers: Vec<FrontierInfo>,
    live: Option<Arc<crate::live::LiveGrid>>,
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
        let mut agent: Option<Agent> = None;
        for sub in &self.spec.subtasks {
            let span = tracing::info_span!("subtask", index = sub.index, kind = sub.kind.as_str());
            let task = self.task_of(sub).instrument(span.clone()).await?;
            match &mut agent {
                Some(a) => a.new_subtask(task),
                None => {
                    agent = Some(Agent::new(
                        &self.cfg().method,
                        self.ctx.prompts.clone(),
                        Sampling::navigation(&self.cfg().vlm),
                        task,
                    ));
                }
            }
            let Some(a) = agent.as_mut() else {
                continue;
            };
            let rec = self.run_subtask(a, sub).instrument(span).await?;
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

    async fn task_of(&self, sub: &SubtaskSpec) -> Result<Task, ActorError> {
        Ok(match &sub.goal {
            SubtaskGoal::Goat {
                category,
                description,
                image,
                instance,
                ..
            } => {
                let picture = match image {
                    Some(g) => Some(
                        self.actors
                            .env
                            .send(RenderGoal {
                                parent: tracing::Span::current(),
                                subtask: sub.index as u32,
                                goal: g.clone(),
                            })
                            .await
                            .map_err(gone("env"))??,
                    ),
                    None => None,
                };
                let kind = match sub.kind {
                    crate::spec::GoalKindTag::Description => GoalKind::Description,
                    crate::spec::GoalKindTag::Image => GoalKind::Image,
                    _ => GoalKind::Object,
                };
                let mut goal = Goal::object(category.clone());
                goal.kind = kind;
                goal.description = description.clone();
                goal.image = picture;
                goal.instance = *instance;
                Task::Goat(goal)
            }
            SubtaskGoal::Question {
                question,
                answer,
                answer_instances,
                ..
            } => Task::Eqa(EqaTask {
                question: question.clone(),
                grounding_answer: Some(answer.clone()),
                grounding_instances: answer_instances.clone(),
            }),
        })
    }

    async fn observe(&mut self) -> Result<Observation, ActorError> {
        let cfg = self.cfg();
        let r = &cfg.runtime;
        let (n, spacing) = if self.step == 0 {
            (r.first_views, r.first_view_spacing_deg)
        } else {
            (r.views, r.view_spacing_deg)
        };
        let agent = AgentState {
            position: self.pos,
            yaw_rad: self.yaw,
        };
        let tilt = cfg.agent.camera_tilt_deg.to_radians();
        let poses = view_offsets(n, spacing)
            .into_iter()
            .map(|off| agent.camera_pose(cfg.agent.camera_height_m, off, tilt))
            .collect();
        let k = PinholeIntrinsics::from_hfov(
            cfg.agent.image_width,
            cfg.agent.image_height,
            cfg.agent.hfov_deg,
        )
        .map_err(|e| ActorError::World {
            actor: "driver",
            message: e.to_string(),
        })?;
        let step = self.step;
        let observed = self
            .actors
            .env
            .send(Observe {
                parent: tracing::Span::current(),
                step,
                poses,
                intrinsics: k,
            })
            .await
            .map_err(gone("env"))
            .and_then(|r| r);
        if let Err(e) = observed {
            // A consumer that failed first (its stream loop reported it before dropping its
            // port) is the cause; the renderer's failed send is only the consequence.
            return Err(self.root_cause().unwrap_or(e));
        }
        let (mut perceived, mut fronts, mut live) = (None, None, None);
        while perceived.is_none() || fronts.is_none() {
            match self
                .next_event("the step's perception and frontiers")
                .await?
            {
                DriverEvent::Perceived {
                    step: s,
                    snapshots,
                    forward,
                    map_bytes,
                } if s == step => {
                    self.map_bytes = self.map_bytes.max(map_bytes);
                    perceived = Some((snapshots, forward));
                }
                DriverEvent::Frontiers {
                    step: s,
                    frontiers,
                    live: l,
                } if s == step => {
                    fronts = Some(frontiers);
                    live = l;
                }
                other => tracing::debug!(?other, "event of another step ignored"),
            }
        }
        let (snapshots, forward) = perceived.unwrap_or_default();
        Ok(Observation {
            snapshots,
            forward,
            frontiers: fronts.unwrap_or_default(),
            live,
        })
    }

    fn dispatch(&self, need: Need, frontiers: &[FrontierInfo]) -> Result<Completion, ActorError> {
        let step = self.step;
        Ok(match need {
            Need::Vlm { id, request } => {
                let kind = request.kind;
                let hashes: Vec<String> = request
                    .parts
                    .iter()
                    .filter_map(|p| match p {
                        scope_vlm::Part::Image(img) => Some(
                            img.content_digest()
                                .iter()
                                .map(|b| format!("{b:02x}"))
                                .collect(),
                        ),
                        scope_vlm::Part::Text(_) => None,
                    })
                    .collect();
                self.ctx.progress.event(ProgressEvent::CallStarted(kind));
                let msg = Ask {
                    parent: tracing::Span::current(),
                    step,
                    request,
                };
                let fut: Pin<Box<dyn Future<Output = Result<CallOutcome, MailboxError>> + Send>> =
                    match kind {
                        CallKind::Potential => Box::pin(self.actors.potential.send(msg)),
                        CallKind::Validate => Box::pin(self.actors.validator.send(msg)),
                        _ => Box::pin(self.actors.policy.send(msg)),
                    };
                Box::pin(async move {
                    let out = fut.await.unwrap_or_else(|e| CallOutcome {
                        kind,
                        text: Err(e.to_string()),
                        prompt_tokens: 0,
                        completion_tokens: 0,
                        cost_usd: 0.0,
                        latency_s: 0.0,
                        panic: Some(format!("actor for {kind} calls is gone: {e}")),
                    });
                    Done::Vlm(id, out, hashes)
                })
            }
            Need::Render { id, frontier } => {
                let cfg = self.cfg();
                let (from, yaw) = frontiers
                    .iter()
                    .find(|f| f.id == frontier)
                    .map_or((self.pos, self.yaw), |f| f.view_from);
                let pose = AgentState {
                    position: from,
                    yaw_rad: yaw,
                }
                .camera_pose(
                    cfg.agent.camera_height_m,
                    0.0,
                    cfg.agent.camera_tilt_deg.to_radians(),
                );
                let fut = self.actors.env.send(RenderFrontier {
                    parent: tracing::Span::current(),
                    step,
                    frontier,
                    pose,
                });
                Box::pin(async move {
                    let r = fut.await.map_err(gone("env")).and_then(|r| r);
                    Done::Rendered(id, frontier, r)
                })
            }
        })
    }

    /// One decision: start the agent's step, serve its needs, return its report.
    async fn decide(
        &mut self,
        agent: &mut Agent,
        obs: &Observation,
        usage: &mut VlmUsage,
    ) -> Result<StepReport, ActorError> {
        let frontiers: Vec<FrontierInput> = obs
            .frontiers
            .iter()
            .filter(|f| !self.given_up.contains(&f.id))
            .map(|f| FrontierInput {
                id: f.id,
                position_xz: [f.centroid.x, f.centroid.z],
                image: f.image.clone(),
            })
            .collect();
        agent
            .start_step(StepInput {
                agent_xz: [self.pos.x, self.pos.z],
                agent_yaw_rad: self.yaw,
                forward: obs.forward.clone(),
                snapshots: obs.snapshots.clone(),
                frontiers,
            })
            .map_err(|e| ActorError::Agent(e.to_string()))?;
        let serial = self.cfg().runtime.schedule == Schedule::Serial;
        let now_s = f64::from(self.step);
        let mut queue: VecDeque<Need> = VecDeque::new();
        let mut inflight: FuturesUnordered<Completion> = FuturesUnordered::new();
        let mut renders: BTreeMap<FrontierId, CallId> = BTreeMap::new();
        // The step's VLM critical path: the estimate phase runs together, decisions in turn.
        let (mut phase1_s, mut chain_s) = (0.0f64, 0.0f64);
        loop {
            while let Some(n) = agent.poll_need() {
                queue.push_back(n);
            }
            if let Some(rep) = agent.poll_outcome() {
                usage.critical_s += phase1_s + chain_s;
                return Ok(rep);
            }
            let busy = |inflight: &FuturesUnordered<Completion>, renders: &BTreeMap<_, _>| {
                !inflight.is_empty() || !renders.is_empty()
            };
            while let Some(n) = queue.front() {
                if serial && busy(&inflight, &renders) {
                    break;
                }
                let _ = n;
                let Some(n) = queue.pop_front() else { break };
                if let Need::Render { id, frontier } = &n {
                    renders.insert(*frontier, *id);
                }
                inflight.push(self.dispatch(n, &obs.frontiers)?);
            }
            if inflight.is_empty() && renders.is_empty() {
                return Err(ActorError::Agent(
                    "the agent's step has no outcome and waits for nothing".into(),
                ));
            }
            let secs = self.cfg().runtime.event_timeout_s;
            tokio::select! {
                done = inflight.next(), if !inflight.is_empty() => match done {
                    Some(Done::Vlm(id, out, hashes)) => {
                        if let Some(p) = out.panic {
                            return Err(ActorError::Panicked { actor: "vlm", message: p });
                        }
                        self.exchanges.push((
                            (self.step, id.0),
                            ExchangeRecord {
                                seq: 0,
                                kind: out.kind.as_str().to_owned(),
                                latency_s: out.latency_s,
                                prompt_tokens: u64::from(out.prompt_tokens),
                                completion_tokens: u64::from(out.completion_tokens),
                                status: match &out.text {
                                    Ok(_) => "ok".to_owned(),
                                    Err(e) => format!("error: {e}"),
                                },
                                response_text: out.text.clone().unwrap_or_default(),
                                image_hashes: hashes,
                            },
                        ));
                        usage.add_call(out.kind, out.text.is_ok());
                        usage.prompt_tokens += u64::from(out.prompt_tokens);
                        usage.completion_tokens += u64::from(out.completion_tokens);
                        usage.cost_usd += out.cost_usd;
                        usage.latency_s += out.latency_s;
                        match out.kind {
                            CallKind::Potential | CallKind::Prefilter => {
                                phase1_s = phase1_s.max(out.latency_s);
                            }
                            _ => chain_s += out.latency_s,
                        }
                        self.ctx.progress.event(ProgressEvent::CallFinished {
                            kind: out.kind,
                            tokens: u64::from(out.prompt_tokens) + u64::from(out.completion_tokens),
                            cost_usd: out.cost_usd,
                            latency_s: out.latency_s,
                            failed: out.text.is_err(),
                        });
                        agent
                            .handle_vlm(now_s, id, out.text)
                            .map_err(|e| ActorError::Agent(e.to_string()))?;
                    }
                    Some(Done::Rendered(id, frontier, Err(e))) => {
                        tracing::warn!(frontier = frontier.0, error = %e, "frontier snapshot failed");
                        renders.remove(&frontier);
                        agent
                            .handle_render(id, None)
                            .map_err(|e| ActorError::Agent(e.to_string()))?;
                    }
                    Some(Done::Rendered(..)) | None => {}
                },
                ev = tokio::time::timeout(Duration::from_secs_f64(secs), self.inbox.recv()) => match ev {
                    Ok(Some(DriverEvent::FrontierImage { frontier, image })) => {
                        if let Some(id) = renders.remove(&frontier) {
                            agent
                                .handle_render(id, image)
                                .map_err(|e| ActorError::Agent(e.to_string()))?;
                        }
                    }
                    Ok(Some(DriverEvent::Failed(e))) => return Err(e),
                    Ok(Some(other)) => tracing::debug!(?other, "event ignored while deciding"),
                    Ok(None) => {
                        return Err(ActorError::Gone {
                            actor: "frontiers",
                            message: "the episode's event stream closed".into(),
                        })
                    }
                    Err(_) => {
                        return Err(ActorError::Timeout {
                            what: "a frontier snapshot".into(),
                            seconds: secs,
                        })
                    }
                },
            }
        }
    }

    async fn plan(&self, target: PlanTarget) -> Result<Option<Hop>, ActorError> {
        self.actors
            .perception
            .send(PlanHop {
                parent: tracing::Span::current(),
                step: self.step,
                from: self.pos,
                target,
                max_hop_m: self.cfg().agent.max_hop_m,
            })
            .await
            .map_err(gone("perception"))?
    }

    /// Moves along `hop`; returns the distance travelled (metres).
    async fn go(&mut self, hop: &Hop, traj: &mut Vec<[f32; 3]>) -> Result<f32, ActorError> {
        let out = self
            .actors
            .env
            .send(Move {
                parent: tracing::Span::current(),
                step: self.step,
                from: self.pos,
                to: hop.to,
                max_hop_m: self.cfg().agent.max_hop_m,
            })
            .await
            .map_err(gone("env"))??;
        if (hop.to - self.pos).norm() > 1e-3 {
            self.yaw = yaw_towards(&self.pos, &hop.to);
        }
        self.pos = out.position;
        traj.push([self.pos.x, self.pos.y, self.pos.z]);
        let bytes = self
            .actors
            .perception
            .send(Moved {
                parent: tracing::Span::current(),
                position: self.pos,
            })
            .await
            .map_err(gone("perception"))??;
        self.map_bytes = self.map_bytes.max(bytes);
        Ok(out.travelled_m)
    }

    async fn geodesic(&self, targets: &[Point3]) -> Result<Option<f32>, ActorError> {
        self.actors
            .env
            .send(Geodesic {
                parent: tracing::Span::current(),
                from: self.pos,
                targets: targets.to_vec(),
            })
            .await
            .map_err(gone("env"))?
    }

    /// Hands the live map of this step to the progress sink (when the step carried a grid).
    fn publish_map(
        &self,
        agent: &Agent,
        obs: &Observation,
        sub: &SubtaskSpec,
        traj: &[[f32; 3]],
    ) -> Option<Arc<crate::live::LiveMap>> {
        let grid = obs.live.clone()?;
        let graph = agent.graph();
        let frontiers = grid
            .frontiers
            .iter()
            .map(|f| crate::live::LiveFrontier {
                id: f.id.0,
                centroid: [f.centroid.x, f.centroid.y, f.centroid.z],
                value: graph.policy_value(f.centroid.x, f.centroid.z),
            })
            .collect();
        let goal = match &sub.goal {
            SubtaskGoal::Goat { category, .. } => category.clone(),
            SubtaskGoal::Question { question, .. } => question.clone(),
        };
        let map = crate::live::LiveMap {
            episode: self.spec.index,
            step: self.step,
            subtask: sub.index as u32,
            goal,
            grid,
            frontiers,
            layer: graph.scalar_layer(),
            trajectory: traj.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect(),
            agent: self.pos,
            goal_points: sub.view_points.clone(),
        };
        let map = Arc::new(map);
        self.ctx.progress.event(ProgressEvent::Map(map.clone()));
        Some(map)
    }

    async fn run_subtask(
        &mut self,
        agent: &mut Agent,
        sub: &SubtaskSpec,
    ) -> Result<SubtaskRecord, ActorError> {
        let cfg = self.ctx.cfg.clone();
        let d_gt = if sub.view_points.is_empty() {
            None
        } else {
            self.geodesic(&sub.view_points).await?
        };
        let mut usage = VlmUsage::default();
        let mut traj = vec![[self.pos.x, self.pos.y, self.pos.z]];
        let mut decisions = Vec::new();
        let mut path_m = 0.0f32;
        let mut steps = 0u32;
        let mut committed: Option<(InstanceId, Option<f32>, bool)> = None;
        let mut final_conf = None;
        let mut forced_final = false;
        let mut answer = None;
        let mut progress: Option<(FrontierId, f32, u32)> = None;
        let mut last_map: Option<Arc<crate::live::LiveMap>> = None;
        let end = loop {
            if steps >= sub.budget {
                break SubtaskEnd::Budget;
            }
            guarded("driver", || self.fault.check("driver", self.step))?;
            // Every await of the step runs in its span; the slot lends it to the stream loops
            // until the iteration ends (on every path: continue, break, error).
            let span = tracing::info_span!("step", step = self.step);
            let _current = self.actors.step_span.set(&span);
            let obs = self.observe().instrument(span.clone()).await?;
            steps += 1;
            metrics::counter!("scope_steps_total").increment(1);
            self.ctx.progress.event(ProgressEvent::Step {
                index: self.spec.index,
            });
            let mut target_object = committed.map(|c| c.0);
            if committed.is_some() {
                last_map = self.publish_map(agent, &obs, sub, &traj).or(last_map);
            } else {
                let rep = self
                    .decide(agent, &obs, &mut usage)
                    .instrument(span.clone())
                    .await?;
                last_map = self.publish_map(agent, &obs, sub, &traj).or(last_map);
                let graph = agent.graph();
                let shown: Vec<(u32, f32)> = obs
                    .frontiers
                    .iter()
                    .map(|f| (f.id.0, graph.policy_value(f.centroid.x, f.centroid.z)))
                    .collect();
                for d in &rep.decisions {
                    decisions.push(decision_row(self.step, d, &shown));
                }
                match rep.outcome {
                    StepOutcome::Frontier { id, .. } => {
                        let Some(f) = obs.frontiers.iter().find(|f| f.id == id) else {
                            self.given_up.insert(id);
                            self.step += 1;
                            continue;
                        };
                        let plan = self.plan(PlanTarget::Point(f.nav_point));
                        match plan.instrument(span.clone()).await? {
                            None => {
                                self.given_up.insert(id);
                            }
                            Some(hop) => {
                                let dist = hop.remaining_m;
                                match &mut progress {
                                    Some((pid, best, stalls)) if *pid == id => {
                                        if dist < *best - 0.25 {
                                            *best = dist;
                                            *stalls = 0;
                                        } else {
                                            *stalls += 1;
                                            if *stalls >= cfg.runtime.stall_steps {
                                                self.given_up.insert(id);
                                            }
                                        }
                                    }
                                    _ => progress = Some((id, dist, 0)),
                                }
                                let moved =
                                    self.go(&hop, &mut traj).instrument(span.clone()).await?;
                                path_m += moved;
                                if moved < 0.05 {
                                    self.given_up.insert(id);
                                }
                                if dist <= cfg.agent.max_hop_m + 0.05 {
                                    // At the navigation point: face the frontier; it is given
                                    // up if it survives the next look.
                                    self.yaw = yaw_towards(&self.pos, &f.centroid);
                                    self.given_up.insert(id);
                                }
                            }
                        }
                    }
                    StepOutcome::Object {
                        instance,
                        confidence,
                        forced,
                        ..
                    } => {
                        committed = Some((instance, confidence, forced));
                        final_conf = confidence;
                        forced_final = forced;
                        target_object = Some(instance);
                    }
                    StepOutcome::Answer {
                        answer: a,
                        confidence,
                        forced,
                        ..
                    } => {
                        answer = Some(a);
                        final_conf = confidence;
                        forced_final = forced;
                        self.step += 1;
                        break SubtaskEnd::Answered;
                    }
                    StepOutcome::End(EndReason::AttemptsExhausted) => {
                        self.step += 1;
                        break SubtaskEnd::AttemptsExhausted;
                    }
                    StepOutcome::End(EndReason::NoOptions) => {
                        self.step += 1;
                        break SubtaskEnd::NoOptions;
                    }
                }
            }
            if let Some(inst) = target_object {
                match self
                    .plan(PlanTarget::Object(inst))
                    .instrument(span.clone())
                    .await?
                {
                    None => {
                        self.step += 1;
                        break SubtaskEnd::Unreachable;
                    }
                    Some(hop) if hop.remaining_m <= cfg.runtime.arrive_distance_m => {
                        self.step += 1;
                        break SubtaskEnd::Reached;
                    }
                    Some(hop) => {
                        path_m += self.go(&hop, &mut traj).instrument(span.clone()).await?;
                        if (hop.goal - self.pos).norm() <= cfg.runtime.arrive_distance_m {
                            self.step += 1;
                            break SubtaskEnd::Reached;
                        }
                    }
                }
            }
            self.step += 1;
        };
        let (final_d, success, spl) = if sub.view_points.is_empty() {
            (None, None, None)
        } else {
            let fd = self.geodesic(&sub.view_points).await?;
            match d_gt {
                None => (fd, None, None),
                Some(dg) => {
                    let ok = fd.is_some_and(|d| d < cfg.runtime.success_distance_m);
                    let spl = if ok {
                        f64::from(dg) / f64::from(dg.max(path_m)).max(1e-9)
                    } else {
                        0.0
                    };
                    (fd, Some(ok), Some(if dg <= 0.0 && ok { 1.0 } else { spl }))
                }
            }
        };
        let (goal, goal_instances, reference) = match &sub.goal {
            SubtaskGoal::Goat {
                category,
                goal_instances,
                ..
            } => (category.clone(), goal_instances.clone(), None),
            SubtaskGoal::Question {
                question, answer, ..
            } => (question.clone(), Vec::new(), Some(answer.clone())),
        };
        self.usage.merge(&usage);
        // The agent's own map at the end: the last step's grid, frontiers and potentials, with
        // the whole trajectory and the final position.
        let agent_map_png = last_map.and_then(|m| {
            let mut m = (*m).clone();
            m.trajectory = traj.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect();
            m.agent = self.pos;
            m.render_png(cfg.runtime.map_px_per_cell)
                .map_err(|e| tracing::warn!(error = %e, "cannot draw the subtask's agent map"))
                .ok()
        });
        Ok(SubtaskRecord {
            episode_index: self.spec.index,
            episode_id: self.spec.id.clone(),
            scene: self.spec.scene.clone(),
            subtask: sub.index,
            goal_type: sub.kind,
            goal,
            success,
            spl,
            d_gt_m: d_gt,
            final_distance_m: final_d,
            path_m,
            steps,
            budget: sub.budget,
            end,
            chosen_instance: committed.map(|c| c.0.0),
            chosen_correct: committed.map(|c| goal_instances.contains(&c.0)),
            final_confidence: final_conf,
            forced: forced_final,
            answer,
            reference_answer: reference,
            trajectory: traj,
            decisions,
            vlm: usage,
            agent_map_png,
        })
    }
}

fn decision_row(
    step: u32,
    d: &scope_agent::step::DecisionRecord,
    potentials: &[(u32, f32)],
) -> DecisionRow {
    let choice = match &d.choice {
        RecordedChoice::Frontier(f) => format!("frontier {}", f.0),
        RecordedChoice::Snapshot {
            snapshot,
            instance: Some(i),
            ..
        } => format!("object {} (snapshot {snapshot})", i.0),
        RecordedChoice::Snapshot { snapshot, .. } => format!("answer (snapshot {snapshot})"),
        RecordedChoice::Malformed(m) => format!("malformed: {m}"),
    };
    DecisionRow {
        step,
        attempt: d.attempt,
        choice,
        confidence: d.confidence,
        verdict: d.verdict.map(|v| format!("{v:?}").to_lowercase()),
        reason: d.reason.clone(),
        potentials: potentials.to_vec(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn view_offsets_follow_the_method() {
        let deg =
            |v: Vec<f32>| -> Vec<i32> { v.iter().map(|r| r.to_degrees().round() as i32).collect() };
        assert_eq!(
            deg(view_offsets(7, 40.0)),
            vec![-120, -80, -40, 40, 80, 120, 0]
        );
        assert_eq!(deg(view_offsets(3, 60.0)), vec![-60, 60, 0]);
        assert_eq!(deg(view_offsets(1, 60.0)), vec![0]);
        assert_eq!(view_offsets(4, 30.0).len(), 4);
    }
}
