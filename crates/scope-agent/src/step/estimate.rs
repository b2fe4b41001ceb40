//! The estimate phase of a step: a potential call for every frontier without an estimate for
//! the current goal (a render first when it has no image), the answers cached as they arrive,
//! and applied to the graph in ascending frontier-id order before the decision.

use super::{Agent, AgentError, Need, Pending};
use crate::potential::{fallback, parse_estimate, potential_request};
use scope_map::FrontierId;
use scope_vlm::VlmRequest;

impl Agent {
    /// Asks for an estimate of every current frontier not yet estimated for the goal (a render
    /// first when the frontier has no image).
    pub(super) fn request_estimates(&mut self) -> Result<(), AgentError> {
        let goal = self.goal();
        let frontiers = self.step_ref().input.frontiers.clone();
        for f in frontiers {
            if let Some(est) = self.cache.get(f.id, &self.goal_key) {
                // A cache hit still feeds the graph the decision reads (once per graph): with
                // `reference_cache` a frontier scored for an earlier goal is not rescored, but
                // its estimate is what the graph holds there, not the prior.
                self.use_estimate(f.id, est);
                continue;
            }
            match &f.image {
                Some(img) => {
                    let req = potential_request(&self.prompts, &goal, img, self.sampling.clone())?;
                    self.push_vlm(
                        Pending::Potential {
                            frontier: f.id,
                            attempt: 1,
                            request: req.clone(),
                        },
                        req,
                    );
                }
                None => {
                    let id = self.id();
                    let st = self.step_mut();
                    st.pending.insert(id, Pending::Render(f.id));
                    st.queue.push(Need::Render { id, frontier: f.id });
                }
            }
        }
        Ok(())
    }

    /// Handles a potential answer: applies the estimate, re-asks a malformed one with the
    /// parser's note while attempts remain, and falls back otherwise.
    pub(super) fn handle_potential(
        &mut self,
        frontier: FrontierId,
        attempt: u32,
        request: VlmRequest,
        answer: Result<String, String>,
    ) {
        match answer
            .as_deref()
            .map(|t| (t, parse_estimate(t, &self.cfg.potential)))
        {
            Ok((_, Ok(est))) => self.apply_estimate(frontier, est),
            Ok((text, Err(e))) if attempt < self.cfg.potential.max_attempts => {
                tracing::debug!(frontier = frontier.0, error = %e, "potential answer malformed; re-asking");
                let req = request.clone().with_correction(text, &e.note);
                self.push_vlm(
                    Pending::Potential {
                        frontier,
                        attempt: attempt + 1,
                        request,
                    },
                    req,
                );
            }
            _ => self.apply_estimate(frontier, fallback(&self.cfg.potential)),
        }
    }

    /// Caches a new estimate and queues it for the graph.
    pub(super) fn apply_estimate(&mut self, fid: FrontierId, est: crate::graph::Potentials) {
        self.cache.insert(fid, &self.goal_key, est);
        self.use_estimate(fid, est);
    }

    /// Makes `est` the frontier's latest P and queues it for the graph unless the graph already
    /// holds this frontier's estimate.
    fn use_estimate(&mut self, fid: FrontierId, est: crate::graph::Potentials) {
        self.latest.insert(fid, est.p);
        if self.in_graph.contains(&fid) {
            return;
        }
        let pos = self
            .step
            .as_ref()
            .and_then(|s| s.input.frontiers.iter().find(|f| f.id == fid))
            .map(|f| f.position_xz);
        if self.cfg.graph.enabled
            && let Some(xz) = pos
            && let Some(st) = self.step.as_mut()
        {
            st.arrived.insert(fid, (xz, est));
        }
    }

    /// Applies the step's estimates to the graph in a canonical order (ascending frontier id),
    /// so the graph a decision sees does not depend on which call returned first.
    pub(super) fn apply_arrived(&mut self) {
        let Some(st) = self.step.as_mut() else {
            return;
        };
        for (fid, ([x, z], est)) in std::mem::take(&mut st.arrived) {
            self.graph.apply(x, z, est);
            self.in_graph.insert(fid);
        }
    }
}
