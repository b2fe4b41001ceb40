//! The actors of one episode (DESIGN.md "Actors"). Each is a thin wrapper: it receives, calls
//! scope-sim / scope-map / scope-vlm code (CPU work on the blocking pool), and sends.
//!
//! - [`env::EnvActor`] — the simulator: renders into loaned iceoryx2 samples, moves the agent.
//! - [`perception::PerceptionActor`] — depth integration, detection, object memory, the
//!   occupancy grid (published over iceoryx2), planning on the agent's map.
//! - [`frontiers::FrontierActor`] — frontier tracking and frontier snapshot images.
//! - [`vlm::PotentialEstimator`], [`vlm::PolicyActor`], [`vlm::ValidatorActor`] — the VLM calls.
//!
//! GraphMemory is not a separate actor: the potential graph lives in the episode driver's
//! sans-IO [`scope_agent::Agent`] together with the policy's prompt building and the
//! reconsideration state. Its updates must be applied in a canonical order before each decision
//! (determinism), and the policy reads it synchronously when it builds the prompt (~15 µs); an
//! actor hop would add a round trip per estimate and overlap nothing.
//!
//! Tracing: every handler runs in an `actor.<name>` info span (field `kind` = the message) whose
//! parent is the driver's span carried in the message ([`crate::messages`]), so the trace reads
//! episode → subtask → step → actor handler → `vlm.call` although handlers run on other
//! arbiters. The stream loops of perception and frontiers have no message to carry a span; they
//! read the driver's current step from a shared [`StepSpan`] slot instead.

pub mod env;
pub mod frontiers;
pub mod perception;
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
