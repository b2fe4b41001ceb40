//! The actors of one episode (DESIGN.md "Actors"). Each is thin: it receives, calls
//! scope-sim / scope-map / scope-vlm / scope-agent code (CPU work on the blocking pool), and
//! sends.
//!
//! - [`env::EnvActor`] — the simulator: renders into loaned iceoryx2 samples, moves the agent.
//! - [`perception::PerceptionActor`] — depth integration, detection, object memory, the
//!   occupancy grid (published over iceoryx2), planning on the agent's map.
//! - [`frontiers::FrontierActor`] — frontier tracking and frontier snapshot images.
//! - [`estimator::PotentialEstimator`] — owns the potential estimator (`scope_agent::estimator`):
//!   one call per new frontier, all in flight at once, each estimate sent to graph memory as it
//!   is known.
//! - [`graph::GraphMemoryActor`] — owns the potential graph (`scope_agent::graph_memory`).
//! - [`policy::PolicyActor`] — owns the policy (`scope_agent::policy::Policy`): prefilter,
//!   decision, attempts; asks graph memory for the values it shows.
//! - [`validator::ValidatorActor`] — owns the validator (`scope_agent::validator::Validator`).
//!
//! The step barrier: the driver starts the policy's decision and the estimator's phase and
//! forwards frontier snapshots to both. The estimator opens the step at graph memory, hands it
//! each estimate and closes the phase after its last one (one sender, so the mailbox keeps the
//! order; graph memory applies the estimates in ascending frontier-id order), and only then
//! tells the policy, which asks graph memory for its values and decides; the policy likewise
//! opens the step at the validator before its first choice. So the values a decision sees do
//! not depend on which call returned first. The four share one arbiter, so none of these
//! messages crosses a thread; only the driver's two starts and the replies do.
//!
//! Tracing: every handler runs in an `actor.<name>` info span (field `kind` = the message) whose
//! parent is the driver's span carried in the message ([`crate::messages`]), so the trace reads
//! episode → subtask → step → actor handler → `vlm.call` although handlers run on other
//! arbiters. The stream loops of perception and frontiers have no message to carry a span; they
//! read the driver's current step from a shared [`StepSpan`] slot instead. The agent's actors
//! open `actor.potential`, `actor.graph`, `actor.policy` and `actor.validator` spans (a VLM
//! call's span is its actor's, with the call kind).

pub mod agent;
pub mod env;
pub mod estimator;
pub mod frontiers;
pub mod graph;
pub mod perception;
pub mod policy;
pub mod validator;
pub mod vlm;

use crate::supervise::{ActorError, blocking};
use std::future::Future;
use std::sync::{Arc, Mutex};
use tracing::Instrument as _;

/// Runs CPU work on the blocking pool (see [`blocking`]) inside `span`: the future is
/// instrumented with it and the closure runs with it entered, so events and spans of the work
/// nest under it.
pub(crate) fn traced_blocking<T, F>(
    actor: &'static str,
    span: tracing::Span,
    f: F,
) -> impl Future<Output = Result<T, ActorError>> + Send + 'static
where
    T: Send + 'static,
    F: FnOnce() -> Result<T, ActorError> + Send + 'static,
{
    let inner = span.clone();
    blocking(actor, move || inner.in_scope(f)).instrument(span)
}

/// The episode driver's current step span, shared with the stream loops of the perception and
/// frontier actors (which are woken by iceoryx2 samples, not by messages that could carry it).
/// Empty ([`tracing::Span::none`]) between steps, so it never keeps a finished step open.
#[derive(Clone, Debug)]
pub struct StepSpan(Arc<Mutex<tracing::Span>>);

impl Default for StepSpan {
    fn default() -> Self {
        Self(Arc::new(Mutex::new(tracing::Span::none())))
    }
}

impl StepSpan {
    /// Makes `span` the current step until the returned guard drops.
    pub fn set(&self, span: &tracing::Span) -> StepSpanGuard {
        *self.lock() = span.clone();
        StepSpanGuard(self.clone())
    }

    /// The current step span (or a disabled span between steps).
    pub fn current(&self) -> tracing::Span {
        self.lock().clone()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, tracing::Span> {
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Clears the [`StepSpan`] slot when the step ends (on every path out of it).
#[derive(Debug)]
pub struct StepSpanGuard(StepSpan);

impl Drop for StepSpanGuard {
    fn drop(&mut self) {
        *self.0.lock() = tracing::Span::none();
    }
}
