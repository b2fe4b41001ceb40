//! How the actors that own a VLM-calling machine make their calls: the potential estimator,
//! the policy and the validator share one [`VlmCaller`] shape — a call through the process-wide
//! gateway, in an `actor.<name>` span under the step that caused it (enclosing the gateway's
//! `vlm.call`), reported to the progress sink as it starts and ends, with a panic inside it
//! caught and returned (it fails the episode, never the arbiter). Calls run as futures beside
//! the actor's mailbox, so many can be in flight while the actor keeps answering.
//!
//! Every call keeps its transcript: the prompt text and the images encoded as the HTTP backend
//! sends them. Images not encoded yet are encoded off the arbiter threads: on the blocking pool
//! before the call when the backend sends encoded images (the HTTP client then finds them in
//! the shared cache), and beside the call otherwise (the in-process surrogate), on the
//! [`crate::background`] pool, whose lower priority leaves the CPU to the episodes' steps;
//! the encoding adds nothing to the call's latency unless it outlasts the call.

use crate::driver::{Progress, ProgressEvent};
use crate::messages::{CallOutcome, CallRecord};
use crate::supervise::{ActorError, FaultPlan, panic_message};
use futures_util::FutureExt as _;
use scope_agent::step::CallId;
use scope_vlm::transcript::Transcript;
use scope_vlm::{Gateway, VlmRequest};
use std::future::Future;
use std::sync::Arc;
use tracing::Instrument as _;

/// What a VLM-calling actor needs to make its calls.
#[derive(Clone, Debug)]
pub struct VlmCaller {
    gateway: Arc<Gateway>,
    fault: FaultPlan,
    progress: Arc<dyn Progress>,
}

impl VlmCaller {
    /// A caller through `gateway`, with the episode's fault plan and progress sink.
    pub fn new(gateway: Arc<Gateway>, fault: FaultPlan, progress: Arc<dyn Progress>) -> Self {
        Self {
            gateway,
            fault,
            progress,
        }
    }

    /// Makes call `id` of step `step` for actor `actor` (`potential`, `policy`, `validator`)
    /// in a span under `parent`; the future never fails (a failed call is an `Err` text, a
    /// panic is [`CallOutcome::panic`]).
    pub fn call(
        &self,
        actor: &'static str,
        parent: &tracing::Span,
        step: u32,
        id: CallId,
        request: Box<VlmRequest>,
    ) -> impl Future<Output = CallRecord> + Send + 'static {
        let gateway = self.gateway.clone();
        let fault = self.fault.clone();
        let progress = self.progress.clone();
        let kind = request.kind;
        let span = match actor {
            "potential" => {
                tracing::info_span!(parent: parent, "actor.potential", kind = kind.as_str(), step)
            }
            "validator" => {
                tracing::info_span!(parent: parent, "actor.validator", kind = kind.as_str(), step)
            }
            _ => tracing::info_span!(parent: parent, "actor.policy", kind = kind.as_str(), step),
        };
        progress.event(ProgressEvent::CallStarted(kind));
        let fut = async move {
            fault.check(actor, step);
            let started = tokio::time::Instant::now();
            let request: Arc<VlmRequest> = Arc::from(request);
            let (answer, transcript) = if gateway.backend_encodes_images() {
                let t = transcript_of(gateway.clone(), request.clone(), Pool::Blocking).await;
                (gateway.call(&request).await, t)
            } else {
                let pending = transcript_of(gateway.clone(), request.clone(), Pool::Background);
                tokio::join!(gateway.call(&request), pending)
            };
            // The cassette key, when the run has a cassette (the gateway hashes the request then;
            // hashing it here too would cost every call its grounding's serialisation).
            let request_hash = match &answer {
                Ok(a) => (a.hash.0 != [0; 32]).then_some(a.hash),
                Err(_) => gateway.cassette().map(|_| request.hash()),
            };
            let outcome = match answer {
                Ok(a) => CallOutcome {
                    kind,
                    text: Ok(a.response.text.clone()),
                    prompt_tokens: a.response.usage.prompt_tokens,
                    completion_tokens: a.response.usage.completion_tokens,
                    cost_usd: a.cost_usd,
                    latency_s: a.latency.as_secs_f64(),
                    panic: None,
                },
                Err(e) => CallOutcome {
                    kind,
                    text: Err(e.to_string()),
                    prompt_tokens: 0,
                    completion_tokens: 0,
                    cost_usd: 0.0,
                    latency_s: started.elapsed().as_secs_f64(),
                    panic: None,
                },
            };
            (outcome, transcript, request_hash)
        }
        .instrument(span);
        std::panic::AssertUnwindSafe(fut)
            .catch_unwind()
            .map(move |r| {
                let (outcome, transcript, request_hash) = r.unwrap_or_else(|p| {
                    let outcome = CallOutcome {
                        kind,
                        text: Err("the actor panicked".to_owned()),
                        prompt_tokens: 0,
                        completion_tokens: 0,
                        cost_usd: 0.0,
                        latency_s: 0.0,
                        panic: Some(panic_message(&*p)),
                    };
                    (outcome, Transcript::default(), None)
                });
                if outcome.panic.is_none() {
                    progress.event(ProgressEvent::CallFinished {
                        kind,
                        tokens: u64::from(outcome.prompt_tokens)
                            + u64::from(outcome.completion_tokens),
                        cost_usd: outcome.cost_usd,
                        latency_s: outcome.latency_s,
                        failed: outcome.text.is_err(),
                    });
                }
                CallRecord {
                    id,
                    outcome,
                    transcript,
                    request_hash,
                }
            })
    }
}

/// Where a transcript's images are encoded.
#[derive(Clone, Copy, Debug)]
enum Pool {
    /// Tokio's blocking pool: the call waits for the encoding (the HTTP backend sends it).
    Blocking,
    /// The low-priority [`crate::background`] pool: bookkeeping beside the call.
    Background,
}

/// The transcript of `request`: from the encoder's cache when every image is encoded already,
/// otherwise encoded on `pool`. An image that cannot be encoded leaves the prompt text without
/// images (the HTTP backend refuses the same request).
async fn transcript_of(gateway: Arc<Gateway>, request: Arc<VlmRequest>, pool: Pool) -> Transcript {
    let known_only = request.parts.iter().any(|p| match p {
        scope_vlm::Part::Image(img) => !img.has_pixels(),
        scope_vlm::Part::Text(_) => false,
    });
    if known_only {
        // An image known by id only (no pixels: tests and benches) has no file to keep.
        return Transcript::text_only(&request);
    }
    if let Some(t) = gateway.cached_transcript(&request) {
        return t;
    }
    let req = request.clone();
    let encode = move || gateway.transcript(&req);
    let encoded = match pool {
        Pool::Blocking => crate::background::blocking(encode).await,
        Pool::Background => crate::background::run(encode).await,
    };
    match encoded {
        Ok(Ok(t)) => t,
        Ok(Err(e)) => {
            tracing::warn!(error = %e, kind = request.kind.as_str(), "transcript without images");
            Transcript::text_only(&request)
        }
        // The request went with the task: the call fails (caught by `call`, which reports it
        // as the actor's panic and fails the episode).
        Err(p) => std::panic::resume_unwind(p),
    }
}

/// The episode failure a call's panic is, if it panicked.
pub(crate) fn panicked(actor: &'static str, rec: &CallRecord) -> Option<ActorError> {
    rec.outcome
        .panic
        .as_ref()
        .map(|message| ActorError::Panicked {
            actor,
            message: message.clone(),
        })
}
