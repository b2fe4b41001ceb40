//! One step's decision as the driver sequences it: the step's inputs handed to the agent's
//! actors ([`crate::actors::agent::AgentActors::decide`], which holds the step barrier), and
//! the step's calls recorded once it is decided. The logic is the actors'.

use super::Driver;
use super::observe::Observation;
use crate::actors::agent::StepRequest;
use crate::messages::CallRecord;
use crate::record::VlmUsage;
use crate::supervise::ActorError;
use scope_agent::policy::FrontierInput;
use scope_agent::step::{CallId, StepInput, StepReport};
use scope_core::frame::AgentState;
use scope_map::FrontierId;
use scope_vlm::CallKind;
use scope_vlm::Image;
use std::sync::Arc;
use std::time::Duration;

impl Driver<'_> {
    /// One decision: the step's estimate phase and decision by the actors; returns the
    /// policy's report and the frontier snapshots rendered during the step, and records the
    /// step's calls.
    pub(super) async fn decide(
        &mut self,
        obs: &Observation,
        usage: &mut VlmUsage,
    ) -> Result<(StepReport, Vec<(FrontierId, Arc<Image>)>), ActorError> {
        let cfg = self.ctx.cfg.clone();
        let step = self.step;
        let parent = tracing::Span::current();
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
        let render_poses = obs
            .frontiers
            .iter()
            .filter(|f| f.image.is_none() && !self.given_up.contains(&f.id))
            .map(|f| {
                let (from, yaw) = f.view_from;
                let pose = AgentState {
                    position: from,
                    yaw_rad: yaw,
                }
                .camera_pose(
                    cfg.agent.camera_height_m,
                    0.0,
                    cfg.agent.camera_tilt_deg.to_radians(),
                );
                (f.id, pose)
            })
            .collect();
        let decided = self
            .actors
            .agent
            .decide(
                StepRequest {
                    parent,
                    step,
                    now_s: f64::from(step),
                    input: StepInput {
                        agent_xz: [self.pos.x, self.pos.z],
                        agent_yaw_rad: self.yaw,
                        forward: obs.forward.clone(),
                        snapshots: obs.snapshots.clone(),
                        frontiers,
                    },
                    render_poses,
                },
                &mut self.inbox,
                Duration::from_secs_f64(cfg.runtime.event_timeout_s),
            )
            .await?;
        self.record_calls(decided.calls, usage);
        Ok((decided.report, decided.rendered))
    }

    /// Records the step's calls — exchanges in the step's canonical order, usage, and the
    /// step's VLM critical path (the estimate phase's calls run together, the decision chain's
    /// in turn).
    fn record_calls(&mut self, mut calls: Vec<CallRecord>, usage: &mut VlmUsage) {
        calls.sort_by_key(|c| c.id);
        let (mut phase1_s, mut chain_s) = (0.0f64, 0.0f64);
        for c in calls {
            let out = &c.outcome;
            usage.add_call(out.kind, out.text.is_ok());
            usage.prompt_tokens += u64::from(out.prompt_tokens);
            usage.completion_tokens += u64::from(out.completion_tokens);
            usage.cost_usd += out.cost_usd;
            usage.latency_s += out.latency_s;
            match (c.id, out.kind) {
                (CallId::Potential { .. } | CallId::Prefilter, _)
                | (_, CallKind::Potential | CallKind::Prefilter) => {
                    phase1_s = phase1_s.max(out.latency_s);
                }
                _ => chain_s += out.latency_s,
            }
            self.record_exchange(c);
        }
        usage.critical_s += phase1_s + chain_s;
    }
}
