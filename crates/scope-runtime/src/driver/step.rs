//! The execution of one step's decision: the agent's needs dispatched to the actors (all at
//! once or one at a time by schedule) and their answers fed back until the agent decides.

use super::observe::Observation;
use super::setup::gone;
use super::{Driver, ProgressEvent};
use crate::messages::{Ask, CallOutcome, DriverEvent, FrontierInfo, RenderFrontier};
use crate::record::VlmUsage;
use crate::supervise::ActorError;
use actix::prelude::*;
use futures_util::stream::{FuturesUnordered, StreamExt as _};
use scope_agent::policy::FrontierInput;
use scope_agent::step::{Agent, CallId, Need, StepInput, StepReport};
use scope_core::config::Schedule;
use scope_core::frame::AgentState;
use scope_map::FrontierId;
use scope_vlm::CallKind;
use std::collections::{BTreeMap, VecDeque};
use std::future::Future;
use std::pin::Pin;
use std::time::Duration;

type Completion = Pin<Box<dyn Future<Output = Done> + Send>>;

enum Done {
    Vlm(CallId, CallOutcome, Vec<String>),
    Rendered(CallId, FrontierId, Result<(), ActorError>),
}

impl Driver<'_> {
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
    pub(super) async fn decide(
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
                position_xz: [f.nav_point.x, f.nav_point.z],
                image: f.image.clone(),
                detected: f.detected.clone(),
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
                        self.record_exchange(id, &out, hashes);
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
                            .handle_render(id, None, Vec::new())
                            .map_err(|e| ActorError::Agent(e.to_string()))?;
                    }
                    Some(Done::Rendered(..)) | None => {}
                },
                ev = tokio::time::timeout(Duration::from_secs_f64(secs), self.inbox.recv()) => match ev {
                    Ok(Some(DriverEvent::FrontierImage { frontier, image, detected })) => {
                        if let Some(id) = renders.remove(&frontier) {
                            agent
                                .handle_render(id, image, detected)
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
}
