//! The agent's four actors of one episode — graph memory, the potential estimator, the policy
//! and the validator — started together, and the step barrier between them as messages
//! ([`AgentActors::decide`]; the order is explained in [`crate::actors`]). The episode driver
//! and `cargo bench --bench agent` both run steps through this one path.

use super::estimator::PotentialEstimator;
use super::graph::GraphMemoryActor;
use super::policy::PolicyActor;
use super::validator::ValidatorActor;
use super::vlm::VlmCaller;
use crate::messages::{
    CallRecord, DriverEvent, EstimateStep, FrontierRendered, NewSubtask, PolicyStart,
    RenderFrontier, Stop,
};
use crate::supervise::{ActorError, gone};
use actix::prelude::*;
use scope_agent::step::{StepInput, StepReport, Task};
use scope_core::Pose;
use scope_core::config::MethodConfig;
use scope_map::FrontierId;
use scope_vlm::Sampling;
use scope_vlm::prompt::PromptSet;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::mpsc::UnboundedReceiver;

/// What starting the agent's actors takes.
#[derive(Clone, Debug)]
pub struct AgentSetup {
    /// The method.
    pub method: MethodConfig,
    /// The prompt templates.
    pub prompts: Arc<PromptSet>,
    /// Sampling of the navigation calls.
    pub sampling: Sampling,
    /// How the calls are made.
    pub caller: VlmCaller,
    /// Where frontier snapshots are rendered (the env actor).
    pub render: Recipient<RenderFrontier>,
    /// One call or render at a time, the estimate phase first (the `serial` schedule).
    pub serial: bool,
}

/// What [`AgentActors::decide`] gives back for a step.
#[derive(Debug)]
pub struct Decided {
    /// The policy's report.
    pub report: StepReport,
    /// Every VLM call of the step, in the order they finished.
    pub calls: Vec<CallRecord>,
    /// The frontier snapshots rendered during the step, in the order they arrived.
    pub rendered: Vec<(FrontierId, Arc<scope_vlm::Image>)>,
}

/// One step for [`AgentActors::decide`].
#[derive(Debug)]
pub struct StepRequest {
    /// The driver's step span.
    pub parent: tracing::Span,
    /// The step.
    pub step: u32,
    /// Virtual time of the step (seconds).
    pub now_s: f64,
    /// The step's inputs.
    pub input: StepInput,
    /// Camera poses `world_from_camera` of the frontiers without a snapshot.
    pub render_poses: Vec<(FrontierId, Pose)>,
}

/// The agent's actors of one episode.
#[derive(Clone, Debug)]
pub struct AgentActors {
    /// Graph memory.
    pub graph: Addr<GraphMemoryActor>,
    /// The potential estimator.
    pub potential: Addr<PotentialEstimator>,
    /// The policy.
    pub policy: Addr<PolicyActor>,
    /// The validator.
    pub validator: Addr<ValidatorActor>,
    serial: bool,
}

impl AgentActors {
    /// Starts the four actors, each on the arbiter `arbiter(k)` gives (k = 0 graph memory,
    /// 1 estimator, 2 policy, 3 validator).
    pub fn start(setup: AgentSetup, arbiter: impl Fn(usize) -> ArbiterHandle) -> Self {
        let AgentSetup {
            method,
            prompts,
            sampling,
            caller,
            render,
            serial,
        } = setup;
        let validator = {
            let v = ValidatorActor::new(&method, prompts.clone(), sampling.clone(), caller.clone());
            ValidatorActor::start_in_arbiter(&arbiter(3), move |_| v)
        };
        let graph = {
            let g = GraphMemoryActor::new(&method);
            GraphMemoryActor::start_in_arbiter(&arbiter(0), move |_| g)
        };
        let policy = {
            let p = PolicyActor::new(
                &method,
                prompts.clone(),
                sampling.clone(),
                caller.clone(),
                graph.clone(),
                validator.clone(),
                serial,
            );
            PolicyActor::start_in_arbiter(&arbiter(2), move |_| p)
        };
        let potential = {
            let p = PotentialEstimator::new(
                &method,
                prompts,
                sampling,
                caller,
                graph.clone(),
                policy.clone().recipient(),
                render,
                serial,
            );
            PotentialEstimator::start_in_arbiter(&arbiter(1), move |_| p)
        };
        Self {
            graph,
            potential,
            policy,
            validator,
            serial,
        }
    }

    /// Switches all four to the next subtask's goal (their mailboxes take it before the
    /// subtask's first step).
    pub fn new_subtask(&self, task: &Task) {
        self.graph.do_send(NewSubtask { task: task.clone() });
        self.potential.do_send(NewSubtask { task: task.clone() });
        self.validator.do_send(NewSubtask { task: task.clone() });
        self.policy.do_send(NewSubtask { task: task.clone() });
    }

    /// One step: the estimate phase and the decision started (they open the step at graph
    /// memory and the validator), frontier snapshots from `inbox` forwarded to the estimator and the policy;
    /// returns the report and every call of the step once both replied (the estimator's reply
    /// comes first: the policy decides on graph memory's values, which it asks for when the
    /// estimator has closed the phase). `inbox` waits at most `event_timeout` for anything.
    ///
    /// # Errors
    /// An actor's failure or absence, a failure reported on `inbox`, or the timeout.
    pub async fn decide(
        &self,
        req: StepRequest,
        inbox: &mut UnboundedReceiver<DriverEvent>,
        event_timeout: Duration,
    ) -> Result<Decided, ActorError> {
        let StepRequest {
            parent,
            step,
            now_s,
            input,
            render_poses,
        } = req;
        // Two messages start the step (the estimator opens it at graph memory, the policy at
        // the validator). The policy's goes first: the estimator tells the policy that the
        // phase is closed as soon as it is, which may be at once (every estimate a cache hit),
        // and the policy's mailbox must have the step's start before that.
        let agent_xz = input.agent_xz;
        let frontiers = input
            .frontiers
            .iter()
            .map(|f| (f.id, f.position_xz, f.image.clone()))
            .collect();
        let decision = self.policy.send(PolicyStart {
            parent: parent.clone(),
            step,
            now_s,
            input,
            hold: self.serial,
        });
        let estimate = self.potential.send(EstimateStep {
            parent,
            step,
            agent_xz,
            frontiers,
            render_poses,
        });
        tokio::pin!(estimate, decision);
        let mut calls: Vec<CallRecord> = Vec::new();
        let mut rendered = Vec::new();
        let (mut estimating, mut report): (bool, Option<StepReport>) = (true, None);
        loop {
            if !estimating && let Some(mut report) = report.take() {
                // The policy counted its own calls; the step's are all of them.
                report.vlm_calls = calls.len() as u32;
                return Ok(Decided {
                    report,
                    calls,
                    rendered,
                });
            }
            tokio::select! {
                r = &mut estimate, if estimating => {
                    calls.extend(r.map_err(gone("potential"))??);
                    estimating = false;
                }
                r = &mut decision, if report.is_none() => {
                    let r = r.map_err(gone("policy"))??;
                    calls.extend(r.calls);
                    report = Some(r.report);
                }
                ev = tokio::time::timeout(event_timeout, inbox.recv()) => match ev {
                    Ok(Some(DriverEvent::FrontierImage { frontier, image, detected })) => {
                        if let Some(img) = &image {
                            rendered.push((frontier, img.clone()));
                        }
                        let r = FrontierRendered { step, frontier, image, detected };
                        // The policy first: the estimator's close of the phase, which the
                        // policy decides on, follows its handling of the last snapshot, so the
                        // snapshot is in the policy's mailbox before the close can be. The
                        // other way round a fast estimate (a cassette replay, a cached answer)
                        // could close the phase first, and the decision would be written
                        // without that frontier's image.
                        self.policy.do_send(r.clone());
                        self.potential.do_send(r);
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
                            what: "a frontier snapshot or the step's decision".into(),
                            seconds: event_timeout.as_secs_f64(),
                        })
                    }
                },
            }
        }
    }

    /// Stops all four.
    pub fn stop(&self) {
        self.graph.do_send(Stop);
        self.potential.do_send(Stop);
        self.policy.do_send(Stop);
        self.validator.do_send(Stop);
    }
}
