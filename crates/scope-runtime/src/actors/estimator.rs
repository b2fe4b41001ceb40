//! The PotentialEstimator actor: owns the episode's [`Estimator`] (potential calls and the
//! estimate cache). For a step ([`EstimateStep`]) it opens the step at graph memory, asks the
//! env actor for the snapshots of
//! frontiers that have none (the images come back through the frontier actor's stream, which
//! the driver forwards as [`FrontierRendered`]), makes the potential calls — all in flight at
//! once, or one at a time on the `serial` schedule — and hands each estimate to graph memory
//! the moment it is known. When nothing is left to wait for, it closes graph memory's estimate
//! phase and replies with the phase's calls.
//!
//! The machine stays in the actor: calls and renders run as futures beside the mailbox and
//! come back as messages to the actor itself, which feeds them to the machine and sends what it
//! produced next (`PotentialEstimator::pump`).

use super::graph::GraphMemoryActor;
use super::vlm::{VlmCaller, panicked};
use crate::messages::{
    CallRecord, EstimateStep, EstimatesClosed, FrontierRendered, GraphBegin, GraphClose,
    GraphEstimate, NewSubtask, RenderFrontier, Stop,
};
use crate::supervise::ActorError;
use actix::prelude::*;
use scope_agent::estimator::Estimator;
use scope_agent::step::{CallId, Need};
use scope_core::Pose;
use scope_core::config::MethodConfig;
use scope_map::FrontierId;
use scope_vlm::Sampling;
use scope_vlm::prompt::PromptSet;
use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use tokio::sync::oneshot;

const NAME: &str = "potential";

type PhaseReply = oneshot::Sender<Result<Vec<CallRecord>, ActorError>>;

/// The estimate phase in progress.
#[derive(Debug)]
struct Phase {
    step: u32,
    parent: tracing::Span,
    /// Camera poses of the frontiers to render.
    poses: BTreeMap<FrontierId, Pose>,
    /// Renders asked for and not yet received.
    renders_out: BTreeSet<FrontierId>,
    /// Calls and renders out.
    in_flight: usize,
    calls: Vec<CallRecord>,
    reply: Option<PhaseReply>,
}

/// The PotentialEstimator actor of one episode.
#[derive(Debug)]
pub struct PotentialEstimator {
    cfg: MethodConfig,
    prompts: Arc<PromptSet>,
    sampling: Sampling,
    estimator: Option<Estimator>,
    caller: VlmCaller,
    graph: Addr<GraphMemoryActor>,
    policy: Recipient<EstimatesClosed>,
    render: Recipient<RenderFrontier>,
    serial: bool,
    phase: Option<Phase>,
}

/// A potential call came back (to the actor itself).
#[derive(Message)]
#[rtype(result = "()")]
struct Answered {
    step: u32,
    record: CallRecord,
}

/// The env actor could not render a frontier's snapshot (to the actor itself).
#[derive(Message)]
#[rtype(result = "()")]
struct RenderFailed {
    step: u32,
    frontier: FrontierId,
    error: ActorError,
}

impl PotentialEstimator {
    /// An estimator for the method `cfg` calling through `caller`, rendering through `render`
    /// (the env actor), feeding `graph` and telling `policy` when a phase is closed; `serial`
    /// makes one call or render at a time.
    #[allow(clippy::too_many_arguments)] // the actor's whole wiring, named at its one caller
    pub fn new(
        cfg: &MethodConfig,
        prompts: Arc<PromptSet>,
        sampling: Sampling,
        caller: VlmCaller,
        graph: Addr<GraphMemoryActor>,
        policy: Recipient<EstimatesClosed>,
        render: Recipient<RenderFrontier>,
        serial: bool,
    ) -> Self {
        Self {
            cfg: cfg.clone(),
            prompts,
            sampling,
            estimator: None,
            caller,
            graph,
            policy,
            render,
            serial,
            phase: None,
        }
    }

    /// Ends the phase with `result` (the reply goes to the driver once).
    fn finish(&mut self, result: Result<Vec<CallRecord>, ActorError>) {
        if let Some(reply) = self.phase.take().and_then(|mut p| p.reply.take()) {
            let _ = reply.send(result);
        }
    }

    /// Hands the machine's estimates to graph memory, sends its next calls and renders, and
    /// closes the phase once it is settled.
    fn pump(&mut self, ctx: &mut Context<Self>) {
        let (Some(est), Some(ph)) = (self.estimator.as_mut(), self.phase.as_mut()) else {
            return;
        };
        while let Some(estimate) = est.poll_estimate() {
            self.graph.do_send(GraphEstimate {
                parent: ph.parent.clone(),
                step: ph.step,
                estimate,
            });
        }
        while !(self.serial && ph.in_flight > 0) {
            let Some(need) = est.poll_need() else { break };
            ph.in_flight += 1;
            let step = ph.step;
            match need {
                Need::Vlm { id, request } => {
                    let call = self.caller.call(NAME, &ph.parent, step, id, request);
                    ctx.spawn(actix::fut::wrap_future::<_, Self>(call).map(
                        move |record, act, ctx| {
                            act.answered(Answered { step, record }, ctx);
                        },
                    ));
                }
                Need::Render { frontier, .. } => {
                    ph.renders_out.insert(frontier);
                    let Some(pose) = ph.poses.get(&frontier).copied() else {
                        ctx.notify(RenderFailed {
                            step,
                            frontier,
                            error: ActorError::Agent(format!(
                                "no camera pose for frontier {}",
                                frontier.0
                            )),
                        });
                        continue;
                    };
                    let sent = self.render.send(RenderFrontier {
                        parent: ph.parent.clone(),
                        step,
                        frontier,
                        pose,
                    });
                    ctx.spawn(actix::fut::wrap_future::<_, Self>(sent).map(
                        move |r, _act, ctx: &mut Context<Self>| {
                            let error = match r {
                                Ok(Ok(())) => return,
                                Ok(Err(e)) => e,
                                Err(e) => ActorError::Gone {
                                    actor: "env",
                                    message: e.to_string(),
                                },
                            };
                            ctx.notify(RenderFailed {
                                step,
                                frontier,
                                error,
                            });
                        },
                    ));
                }
            }
        }
        if !(est.is_settled() && ph.in_flight == 0) {
            return;
        }
        // The close goes out after the last estimate, from this one sender, and the policy
        // hears of it only then: graph memory applies them all before the policy's ask.
        let step = ph.step;
        let close = GraphClose {
            parent: ph.parent.clone(),
            step,
        };
        let calls = std::mem::take(&mut ph.calls);
        self.graph.do_send(close);
        self.policy.do_send(EstimatesClosed { step });
        self.finish(Ok(calls));
    }

    fn answered(&mut self, msg: Answered, ctx: &mut Context<Self>) {
        let Some(ph) = self.phase.as_mut().filter(|p| p.step == msg.step) else {
            return;
        };
        ph.in_flight -= 1;
        if let Some(e) = panicked(NAME, &msg.record) {
            self.finish(Err(e));
            return;
        }
        if let Some(est) = self.estimator.as_mut() {
            est.handle_vlm(msg.record.id, msg.record.outcome.text.clone());
        }
        ph.calls.push(msg.record);
        self.pump(ctx);
    }

    /// A render came back (`None`: it failed; the frontier gets the fallback estimate).
    fn rendered(
        &mut self,
        step: u32,
        frontier: FrontierId,
        image: Option<&Arc<scope_vlm::Image>>,
        ctx: &mut Context<Self>,
    ) {
        let Some(ph) = self.phase.as_mut().filter(|p| p.step == step) else {
            return;
        };
        if !ph.renders_out.remove(&frontier) {
            return;
        }
        ph.in_flight -= 1;
        let handled = self
            .estimator
            .as_mut()
            .map(|est| est.handle_render(CallId::Render(frontier), image));
        if let Some(Err(e)) = handled {
            self.finish(Err(ActorError::Agent(e.to_string())));
            return;
        }
        self.pump(ctx);
    }
}

impl Actor for PotentialEstimator {
    type Context = Context<Self>;
}

impl Handler<NewSubtask> for PotentialEstimator {
    type Result = ();

    fn handle(&mut self, msg: NewSubtask, _ctx: &mut Context<Self>) {
        match &mut self.estimator {
            Some(e) => e.new_subtask(&msg.task),
            None => {
                self.estimator = Some(Estimator::new(
                    &self.cfg,
                    self.prompts.clone(),
                    self.sampling.clone(),
                    &msg.task,
                ));
            }
        }
        self.finish(Err(ActorError::Agent(
            "a new subtask began during an estimate phase".into(),
        )));
    }
}

impl Handler<EstimateStep> for PotentialEstimator {
    type Result = ResponseFuture<Result<Vec<CallRecord>, ActorError>>;

    fn handle(&mut self, msg: EstimateStep, ctx: &mut Context<Self>) -> Self::Result {
        let span = tracing::info_span!(parent: &msg.parent, "actor.potential", kind = "estimate_step",
            step = msg.step, frontiers = msg.frontiers.len());
        // Graph memory hears of the step from this one sender, before its estimates.
        self.graph.do_send(GraphBegin {
            parent: msg.parent.clone(),
            step: msg.step,
            agent_xz: msg.agent_xz,
            frontiers: msg.frontiers.iter().map(|(id, xz, _)| (*id, *xz)).collect(),
        });
        let Some(est) = self.estimator.as_mut() else {
            return Box::pin(async {
                Err(ActorError::Agent(
                    "an estimate phase before any subtask".into(),
                ))
            });
        };
        let images: Vec<_> = msg
            .frontiers
            .into_iter()
            .map(|(id, _, image)| (id, image))
            .collect();
        if let Err(e) = span.in_scope(|| est.start_step(&images)) {
            return Box::pin(async move { Err(ActorError::Agent(e.to_string())) });
        }
        // A phase still open is abandoned (its driver has given up on that step).
        self.finish(Err(ActorError::Agent(
            "the estimate phase was replaced by the next step's".into(),
        )));
        let (tx, rx) = oneshot::channel();
        self.phase = Some(Phase {
            step: msg.step,
            parent: msg.parent,
            poses: msg.render_poses.into_iter().collect(),
            renders_out: BTreeSet::new(),
            in_flight: 0,
            calls: Vec::new(),
            reply: Some(tx),
        });
        span.in_scope(|| self.pump(ctx));
        Box::pin(async move {
            rx.await.unwrap_or_else(|_| {
                Err(ActorError::Gone {
                    actor: NAME,
                    message: "the estimator stopped during the estimate phase".into(),
                })
            })
        })
    }
}

impl Handler<FrontierRendered> for PotentialEstimator {
    type Result = ();

    fn handle(&mut self, msg: FrontierRendered, ctx: &mut Context<Self>) {
        self.rendered(msg.step, msg.frontier, msg.image.as_ref(), ctx);
    }
}

impl Handler<RenderFailed> for PotentialEstimator {
    type Result = ();

    fn handle(&mut self, msg: RenderFailed, ctx: &mut Context<Self>) {
        tracing::warn!(frontier = msg.frontier.0, error = %msg.error, "frontier snapshot failed");
        self.rendered(msg.step, msg.frontier, None, ctx);
    }
}

impl Handler<Stop> for PotentialEstimator {
    type Result = ();

    fn handle(&mut self, _msg: Stop, ctx: &mut Context<Self>) {
        ctx.stop();
    }
}
