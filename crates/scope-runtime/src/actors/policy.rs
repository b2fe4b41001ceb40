//! The Policy actor: owns the episode's [`Policy`] (prefilter, decision prompt, parsing,
//! attempts). For a step ([`PolicyStart`]) it sends the class prefilter at once (or, on the
//! `serial` schedule, once the estimate phase is over); when the estimator says the phase is
//! closed ([`EstimatesClosed`]) it asks graph memory for the values it shows ([`GraphValues`]),
//! then makes the decision call, hands snapshot choices to the validator actor ([`ValidateChoice`])
//! and re-decides on a rejection, and replies with the step's report and every call of its
//! decision chain.
//!
//! As in the estimator, the machine stays in the actor; calls, graph memory's values and the
//! validator's replies come back as messages to the actor itself (`PolicyActor::pump`).

use super::graph::GraphMemoryActor;
use super::validator::ValidatorActor;
use super::vlm::{VlmCaller, panicked};
use crate::messages::{
    CallRecord, EstimatesClosed, FrontierRendered, GraphValues, NewSubtask, PolicyReport,
    PolicyStart, Stop, ValidateChoice, ValidatorBegin,
};
use crate::supervise::ActorError;
use actix::prelude::*;
use scope_agent::policy::{Policy, PolicyNeed};
use scope_agent::validator::ValidatorReply;
use scope_core::config::MethodConfig;
use scope_map::FrontierId;
use scope_vlm::Sampling;
use scope_vlm::prompt::PromptSet;
use std::collections::BTreeMap;
use std::sync::Arc;
use tokio::sync::oneshot;

const NAME: &str = "policy";

/// The decision in progress.
#[derive(Debug)]
struct Phase {
    step: u32,
    parent: tracing::Span,
    now_s: f64,
    /// Calls held until the estimate phase is closed (`serial`).
    held: bool,
    /// Calls and validations out.
    in_flight: usize,
    calls: Vec<CallRecord>,
    reply: Option<oneshot::Sender<Result<PolicyReport, ActorError>>>,
}

/// The Policy actor of one episode.
#[derive(Debug)]
pub struct PolicyActor {
    cfg: MethodConfig,
    prompts: Arc<PromptSet>,
    sampling: Sampling,
    policy: Option<Policy>,
    caller: VlmCaller,
    graph: Addr<GraphMemoryActor>,
    validator: Addr<ValidatorActor>,
    serial: bool,
    phase: Option<Phase>,
    /// The close of a step the policy has not started yet (kept for its start; the driver
    /// sends the start first, so this only guards the order).
    early: Option<EstimatesClosed>,
}

/// A prefilter or decision call came back (to the actor itself).
#[derive(Message)]
#[rtype(result = "()")]
struct Answered {
    step: u32,
    record: CallRecord,
}

/// Graph memory's values arrived (to the actor itself).
#[derive(Message)]
#[rtype(result = "()")]
struct Values {
    step: u32,
    values: Result<BTreeMap<FrontierId, Option<f32>>, ActorError>,
}

/// The validator replied (to the actor itself).
#[derive(Message)]
#[rtype(result = "()")]
struct Verdict {
    step: u32,
    reply: Result<(ValidatorReply, Option<CallRecord>), ActorError>,
}

impl PolicyActor {
    /// A policy for the method `cfg` calling through `caller`, reading its values from
    /// `graph` and validating through `validator`; `serial` makes one call at a time.
    pub fn new(
        cfg: &MethodConfig,
        prompts: Arc<PromptSet>,
        sampling: Sampling,
        caller: VlmCaller,
        graph: Addr<GraphMemoryActor>,
        validator: Addr<ValidatorActor>,
        serial: bool,
    ) -> Self {
        Self {
            cfg: cfg.clone(),
            prompts,
            sampling,
            policy: None,
            caller,
            graph,
            validator,
            serial,
            phase: None,
            early: None,
        }
    }

    fn finish(&mut self, result: Result<PolicyReport, ActorError>) {
        if let Some(reply) = self.phase.take().and_then(|mut p| p.reply.take()) {
            let _ = reply.send(result);
        }
    }

    /// The phase of `step`, if it is the one in progress.
    fn phase_of(&mut self, step: u32) -> Option<&mut Phase> {
        self.phase.as_mut().filter(|p| p.step == step)
    }

    /// Sends the machine's next calls and validations, and replies once the step is decided.
    fn pump(&mut self, ctx: &mut Context<Self>) {
        let (Some(policy), Some(ph)) = (self.policy.as_mut(), self.phase.as_mut()) else {
            return;
        };
        while !(ph.held || (self.serial && ph.in_flight > 0)) {
            let Some(need) = policy.poll_need() else {
                break;
            };
            ph.in_flight += 1;
            let step = ph.step;
            match need {
                PolicyNeed::Vlm { id, request } => {
                    let call = self.caller.call(NAME, &ph.parent, step, id, request);
                    ctx.spawn(actix::fut::wrap_future::<_, Self>(call).map(
                        move |record, act, ctx| {
                            act.answered(Answered { step, record }, ctx);
                        },
                    ));
                }
                PolicyNeed::Validate(case) => {
                    let asked = self.validator.send(ValidateChoice {
                        parent: ph.parent.clone(),
                        step,
                        case,
                    });
                    ctx.spawn(
                        actix::fut::wrap_future::<_, Self>(asked).map(move |r, act, ctx| {
                            let reply = r.unwrap_or_else(|e| {
                                Err(ActorError::Gone {
                                    actor: "validator",
                                    message: e.to_string(),
                                })
                            });
                            act.verdict(Verdict { step, reply }, ctx);
                        }),
                    );
                }
            }
        }
        if let Some(report) = policy.poll_outcome() {
            let calls = std::mem::take(&mut ph.calls);
            self.finish(Ok(PolicyReport { report, calls }));
        }
    }

    fn answered(&mut self, msg: Answered, ctx: &mut Context<Self>) {
        let Some(ph) = self.phase_of(msg.step) else {
            return;
        };
        ph.in_flight -= 1;
        let now_s = ph.now_s;
        if let Some(e) = panicked(NAME, &msg.record) {
            self.finish(Err(e));
            return;
        }
        let text = msg.record.outcome.text.clone();
        let id = msg.record.id;
        ph.calls.push(msg.record);
        let handled = self.policy.as_mut().map(|p| p.handle_vlm(now_s, id, text));
        if let Some(Err(e)) = handled {
            self.finish(Err(ActorError::Agent(e.to_string())));
            return;
        }
        self.pump(ctx);
    }

    fn values(&mut self, msg: Values, ctx: &mut Context<Self>) {
        if self.phase_of(msg.step).is_none() {
            return;
        }
        let handled = match msg.values {
            Ok(v) => self.policy.as_mut().map(|p| p.handle_values(v)),
            Err(e) => {
                self.finish(Err(e));
                return;
            }
        };
        if let Some(Err(e)) = handled {
            self.finish(Err(ActorError::Agent(e.to_string())));
            return;
        }
        self.pump(ctx);
    }

    fn verdict(&mut self, msg: Verdict, ctx: &mut Context<Self>) {
        let Some(ph) = self.phase_of(msg.step) else {
            return;
        };
        ph.in_flight -= 1;
        let now_s = ph.now_s;
        let reply = match msg.reply {
            Ok((reply, record)) => {
                ph.calls.extend(record);
                reply
            }
            Err(e) => {
                self.finish(Err(e));
                return;
            }
        };
        let handled = self.policy.as_mut().map(|p| p.handle_verdict(now_s, reply));
        if let Some(Err(e)) = handled {
            self.finish(Err(ActorError::Agent(e.to_string())));
            return;
        }
        self.pump(ctx);
    }
}

impl Actor for PolicyActor {
    type Context = Context<Self>;
}

impl Handler<NewSubtask> for PolicyActor {
    type Result = ();

    fn handle(&mut self, msg: NewSubtask, _ctx: &mut Context<Self>) {
        match &mut self.policy {
            Some(p) => p.new_subtask(msg.task),
            None => {
                self.policy = Some(Policy::new(
                    &self.cfg,
                    self.prompts.clone(),
                    self.sampling.clone(),
                    msg.task,
                ));
            }
        }
        self.finish(Err(ActorError::Agent(
            "a new subtask began during a decision".into(),
        )));
    }
}

impl Handler<PolicyStart> for PolicyActor {
    type Result = ResponseFuture<Result<PolicyReport, ActorError>>;

    fn handle(&mut self, msg: PolicyStart, ctx: &mut Context<Self>) -> Self::Result {
        let span = tracing::info_span!(parent: &msg.parent, "actor.policy", kind = "start",
            step = msg.step);
        // The validator hears of the step from this one sender, before its first choice.
        self.validator.do_send(ValidatorBegin { step: msg.step });
        let Some(policy) = self.policy.as_mut() else {
            return Box::pin(async {
                Err(ActorError::Agent("a decision before any subtask".into()))
            });
        };
        if let Err(e) = span.in_scope(|| policy.start_step(msg.input)) {
            return Box::pin(async move { Err(ActorError::Agent(e.to_string())) });
        }
        self.finish(Err(ActorError::Agent(
            "the decision was replaced by the next step's".into(),
        )));
        let (tx, rx) = oneshot::channel();
        self.phase = Some(Phase {
            step: msg.step,
            parent: msg.parent,
            now_s: msg.now_s,
            held: msg.hold,
            in_flight: 0,
            calls: Vec::new(),
            reply: Some(tx),
        });
        span.in_scope(|| self.pump(ctx));
        if let Some(early) = self.early.take().filter(|e| e.step == msg.step) {
            <Self as Handler<EstimatesClosed>>::handle(self, early, ctx);
        }
        Box::pin(async move {
            rx.await.unwrap_or_else(|_| {
                Err(ActorError::Gone {
                    actor: NAME,
                    message: "the policy stopped during a decision".into(),
                })
            })
        })
    }
}

impl Handler<FrontierRendered> for PolicyActor {
    type Result = ();

    fn handle(&mut self, msg: FrontierRendered, _ctx: &mut Context<Self>) {
        if self.phase_of(msg.step).is_none() {
            return;
        }
        if let Some(p) = self.policy.as_mut() {
            p.handle_render(msg.frontier, msg.image, msg.detected);
        }
    }
}

impl Handler<EstimatesClosed> for PolicyActor {
    type Result = ();

    fn handle(&mut self, msg: EstimatesClosed, ctx: &mut Context<Self>) {
        let step = msg.step;
        let Some(ph) = self.phase_of(step) else {
            if self.phase.as_ref().is_none_or(|p| p.step < step) {
                self.early = Some(msg);
            }
            return;
        };
        // Serial: the prefilter may go now that the estimate phase is over.
        ph.held = false;
        let parent = ph.parent.clone();
        let _s =
            tracing::info_span!(parent: &parent, "actor.policy", kind = "values", step).entered();
        let asked = self.graph.send(GraphValues { parent, step });
        ctx.spawn(
            actix::fut::wrap_future::<_, Self>(asked).map(move |r, act, ctx| {
                let values = r.map_err(|e| ActorError::Gone {
                    actor: "graph",
                    message: e.to_string(),
                });
                act.values(Values { step, values }, ctx);
            }),
        );
        self.pump(ctx);
    }
}

impl Handler<Stop> for PolicyActor {
    type Result = ();

    fn handle(&mut self, _msg: Stop, ctx: &mut Context<Self>) {
        ctx.stop();
    }
}
