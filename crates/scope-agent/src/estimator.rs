//! The potential estimator (METHOD.md §6) as a sans-IO state machine: the estimate phase of a
//! step.
//!
//! [`Estimator::start_step`] takes the step's frontiers. Every frontier with an estimate for the
//! current goal in the cache yields it at once; every other one gets a potential call (a render
//! of its snapshot first when it has no image). [`Estimator::poll_need`] hands out the renders
//! and calls, [`Estimator::handle_render`] / [`Estimator::handle_vlm`] take the results in any
//! order (a malformed answer is re-asked with the parser's note while attempts remain; a frontier
//! whose calls all fail gets the fallback estimate), and [`Estimator::poll_estimate`] yields each
//! estimate as it is known, for graph memory. [`Estimator::is_settled`] says when nothing is left
//! to wait for: the estimate phase can close. The cache lives for the episode.

use crate::graph::Potentials;
use crate::graph_memory::Estimate;
use crate::potential::{GoalKey, PotentialCache, fallback, parse_estimate, potential_request};
use crate::step::{AgentError, CallId, Need, Task};
use scope_core::config::MethodConfig;
use scope_core::config::{ExplorationKind, PotentialConfig};
use scope_map::FrontierId;
use scope_vlm::prompt::{Goal, PromptSet};
use scope_vlm::{Image, Sampling, VlmRequest};
use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;

/// The potential calls and renders of the step in progress.
#[derive(Debug, Default)]
struct EstimateStep {
    /// Calls and renders handed out and not answered yet (a call keeps its request, to re-ask).
    pending: BTreeMap<CallId, Option<VlmRequest>>,
    /// Needs not handed out yet.
    queue: VecDeque<Need>,
    /// Estimates not yet taken by [`Estimator::poll_estimate`].
    ready: VecDeque<Estimate>,
}

/// The potential estimator of an episode (see the module doc).
#[derive(Debug)]
pub struct Estimator {
    cfg: PotentialConfig,
    enabled: bool,
    prompts: Arc<PromptSet>,
    sampling: Sampling,
    goal: Goal,
    goal_key: GoalKey,
    cache: PotentialCache,
    step: EstimateStep,
}

/// The goal potentials are estimated for ([`Task::goal`]) and its cache key.
fn goal_of(task: &Task) -> (Goal, GoalKey) {
    let key = match task {
        Task::Goat(g) => GoalKey::of(g),
        Task::Eqa(q) => GoalKey::question(&q.question),
    };
    (task.goal(), key)
}

impl Estimator {
    /// The estimator of `task` for the method `cfg` (it estimates nothing when the method has no
    /// potentials or does not explore by the VLM).
    pub fn new(
        cfg: &MethodConfig,
        prompts: Arc<PromptSet>,
        sampling: Sampling,
        task: &Task,
    ) -> Self {
        let (goal, goal_key) = goal_of(task);
        Self {
            cfg: cfg.potential.clone(),
            enabled: cfg.potential.enabled && cfg.exploration == ExplorationKind::Vlm,
            prompts,
            sampling,
            goal,
            goal_key,
            cache: PotentialCache::new(cfg.potential.reference_cache),
            step: EstimateStep::default(),
        }
    }

    /// Switches to the next subtask's goal; the cache persists.
    pub fn new_subtask(&mut self, task: &Task) {
        (self.goal, self.goal_key) = goal_of(task);
        self.step = EstimateStep::default();
    }

    /// The estimate cache.
    pub fn cache(&self) -> &PotentialCache {
        &self.cache
    }

    /// Replaces the estimate cache (tests: a new agent sharing an old one's cache).
    #[cfg(test)]
    pub(crate) fn replace_cache(&mut self, cache: PotentialCache) {
        self.cache = cache;
    }

    /// Starts a step's estimate phase over `frontiers` (id and snapshot image, if rendered).
    /// A phase still running is abandoned.
    ///
    /// # Errors
    /// [`AgentError::Prompt`] when a request cannot be rendered.
    pub fn start_step(
        &mut self,
        frontiers: &[(FrontierId, Option<Arc<Image>>)],
    ) -> Result<(), AgentError> {
        self.step = EstimateStep::default();
        if !self.enabled {
            return Ok(());
        }
        for (id, image) in frontiers {
            if let Some(est) = self.cache.get(*id, &self.goal_key) {
                // A cache hit still feeds the graph the decision reads (once per graph): with
                // `reference_cache` a frontier scored for an earlier goal is not rescored, but
                // its estimate is what the graph holds there, not the prior.
                self.step.ready.push_back(Estimate {
                    frontier: *id,
                    potentials: est,
                });
                continue;
            }
            match image {
                Some(img) => self.ask(*id, 1, self.request(img)?),
                None => {
                    let rid = CallId::Render(*id);
                    self.step.pending.insert(rid, None);
                    self.step.queue.push_back(Need::Render {
                        id: rid,
                        frontier: *id,
                    });
                }
            }
        }
        Ok(())
    }

    fn request(&self, image: &Arc<Image>) -> Result<VlmRequest, AgentError> {
        Ok(potential_request(
            &self.prompts,
            &self.goal,
            image,
            self.sampling.clone(),
        )?)
    }

    /// Queues the first potential call of `frontier` (`attempt` 1) or another one.
    fn ask(&mut self, frontier: FrontierId, attempt: u32, request: VlmRequest) {
        self.ask_with(frontier, attempt, request.clone(), request);
    }

    /// Queues potential call `attempt` of `frontier`, sending `sent` and keeping `base` (the
    /// request without corrections) for a re-ask.
    fn ask_with(&mut self, frontier: FrontierId, attempt: u32, base: VlmRequest, sent: VlmRequest) {
        let id = CallId::Potential { frontier, attempt };
        self.step.pending.insert(id, Some(base));
        self.step.queue.push_back(Need::Vlm {
            id,
            request: Box::new(sent),
        });
    }

    /// The next render or call the phase needs, if any (drain until `None`).
    pub fn poll_need(&mut self) -> Option<Need> {
        self.step.queue.pop_front()
    }

    /// The next estimate known, if any (drain until `None`).
    pub fn poll_estimate(&mut self) -> Option<Estimate> {
        self.step.ready.pop_front()
    }

    /// Whether nothing of the phase is left to wait for: every need handed out was answered and
    /// every estimate taken.
    pub fn is_settled(&self) -> bool {
        self.step.pending.is_empty() && self.step.queue.is_empty() && self.step.ready.is_empty()
    }

    /// Whether `id` is one of this phase's pending renders or calls.
    pub fn owns(&self, id: CallId) -> bool {
        self.step.pending.contains_key(&id)
    }

    /// Takes a rendered frontier snapshot (`None`: the render failed; the frontier then gets
    /// the fallback estimate). Unknown ids are ignored.
    ///
    /// # Errors
    /// [`AgentError::Prompt`] when a request cannot be rendered.
    pub fn handle_render(
        &mut self,
        id: CallId,
        image: Option<&Arc<Image>>,
    ) -> Result<(), AgentError> {
        let CallId::Render(frontier) = id else {
            return Ok(());
        };
        if self.step.pending.remove(&id).is_none() {
            return Ok(());
        }
        match image {
            Some(img) => self.ask(frontier, 1, self.request(img)?),
            None => self.found(frontier, fallback(&self.cfg)),
        }
        Ok(())
    }

    /// Takes a potential answer (`Err`: the call failed for good, with its message): the
    /// estimate, a re-ask of a malformed answer while attempts remain, or the fallback.
    /// Unknown ids are ignored.
    pub fn handle_vlm(&mut self, id: CallId, answer: Result<String, String>) {
        let CallId::Potential { frontier, attempt } = id else {
            return;
        };
        let Some(Some(request)) = self.step.pending.remove(&id) else {
            return;
        };
        match answer.as_deref().map(|t| (t, parse_estimate(t, &self.cfg))) {
            Ok((_, Ok(est))) => self.found(frontier, est),
            Ok((text, Err(e))) if attempt < self.cfg.max_attempts => {
                tracing::debug!(frontier = frontier.0, error = %e, "potential answer malformed; re-asking");
                let sent = request.clone().with_correction(text, &e.note);
                self.ask_with(frontier, attempt + 1, request, sent);
            }
            _ => self.found(frontier, fallback(&self.cfg)),
        }
    }

    /// Caches a new estimate and makes it ready for graph memory.
    fn found(&mut self, frontier: FrontierId, potentials: Potentials) {
        self.cache.insert(frontier, &self.goal_key, potentials);
        self.step.ready.push_back(Estimate {
            frontier,
            potentials,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::img;

    const POT: &str = "Semantic richness: High\nExplorability: Medium\nGoal relevance: High\nScore: 4.5\nReason: bedroom.";

    fn estimator() -> Estimator {
        Estimator::new(
            &MethodConfig::default(),
            Arc::new(PromptSet::embedded().unwrap()),
            Sampling::default(),
            &Task::Goat(Goal::object("bed")),
        )
    }

    #[test]
    fn renders_first_then_calls_retries_and_the_cache() {
        let mut e = estimator();
        e.start_step(&[(FrontierId(0), None), (FrontierId(1), Some(img(1)))])
            .unwrap();
        let a = e.poll_need().unwrap();
        let b = e.poll_need().unwrap();
        assert!(e.poll_need().is_none());
        assert!(matches!(
            a,
            Need::Render {
                frontier: FrontierId(0),
                ..
            }
        ));
        let Need::Vlm { id: call, .. } = b else {
            panic!("{b:?}")
        };
        assert_eq!(
            call,
            CallId::Potential {
                frontier: FrontierId(1),
                attempt: 1
            }
        );
        // A malformed answer is re-asked with the parser's note.
        e.handle_vlm(call, Ok("no idea".into()));
        let Some(Need::Vlm { id: again, request }) = e.poll_need() else {
            panic!("a re-ask")
        };
        assert_eq!(
            again,
            CallId::Potential {
                frontier: FrontierId(1),
                attempt: 2
            }
        );
        assert!(request.parts.len() > 1);
        e.handle_vlm(again, Ok(POT.into()));
        assert_eq!(e.poll_estimate().map(|x| x.frontier), Some(FrontierId(1)));
        assert!(!e.is_settled(), "the render is still out");
        // A failed render gets the fallback estimate.
        e.handle_render(CallId::Render(FrontierId(0)), None)
            .unwrap();
        let f = e.poll_estimate().unwrap();
        assert_eq!(f.potentials, fallback(&MethodConfig::default().potential));
        assert!(e.is_settled());
        // Next step: both are cache hits, ready at once, and nothing is asked.
        e.start_step(&[(FrontierId(0), None), (FrontierId(1), None)])
            .unwrap();
        assert!(e.poll_need().is_none());
        assert_eq!(e.poll_estimate().map(|x| x.frontier), Some(FrontierId(0)));
        assert_eq!(e.poll_estimate().map(|x| x.frontier), Some(FrontierId(1)));
        assert!(e.is_settled());
    }

    #[test]
    fn an_estimator_without_potentials_is_settled_at_once() {
        let mut cfg = MethodConfig::default();
        cfg.potential.enabled = false;
        let mut e = Estimator::new(
            &cfg,
            Arc::new(PromptSet::embedded().unwrap()),
            Sampling::default(),
            &Task::Goat(Goal::object("bed")),
        );
        e.start_step(&[(FrontierId(0), None)]).unwrap();
        assert!(e.poll_need().is_none() && e.is_settled());
    }
}
