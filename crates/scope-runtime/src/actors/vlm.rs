//! The actors that talk to the VLM: PotentialEstimator (one call per new frontier, all in flight
//! at once), Policy (class prefilter and decision calls) and Validator (CONFIRM / REJECT). They
//! share one shape — a call through the process-wide gateway — and differ by role, so they are
//! one generic actor with a role marker. Handlers return a non-atomic future: the mailbox keeps
//! answering while many calls are in flight (DESIGN.md: `AtomicResponse` would serialise them).
//! Each call runs in an `actor.vlm` span (under the driver's step span carried in the message),
//! which encloses the gateway's `vlm.call` span.

use crate::messages::{Ask, CallOutcome, Stop};
use crate::supervise::{FaultPlan, panic_message};
use actix::prelude::*;
use futures_util::FutureExt as _;
use scope_vlm::Gateway;
use std::marker::PhantomData;
use std::sync::Arc;
use tracing::Instrument as _;

/// A role of a VLM-calling actor.
pub trait Role: Unpin + 'static {
    /// The actor's name (`potential`, `policy`, `validator`).
    const NAME: &'static str;
}

/// Potential estimation.
#[derive(Debug)]
pub struct PotentialRole;
impl Role for PotentialRole {
    const NAME: &'static str = "potential";
}

/// Prefilter and decision.
#[derive(Debug)]
pub struct PolicyRole;
impl Role for PolicyRole {
    const NAME: &'static str = "policy";
}

/// Self-reconsideration.
#[derive(Debug)]
pub struct ValidatorRole;
impl Role for ValidatorRole {
    const NAME: &'static str = "validator";
}

/// A VLM-calling actor of one episode.
#[derive(Debug)]
pub struct VlmActor<R: Role> {
    gateway: Arc<Gateway>,
    fault: FaultPlan,
    role: PhantomData<R>,
}

/// The PotentialEstimator actor.
pub type PotentialEstimator = VlmActor<PotentialRole>;
/// The Policy actor.
pub type PolicyActor = VlmActor<PolicyRole>;
/// The Validator actor.
pub type ValidatorActor = VlmActor<ValidatorRole>;

impl<R: Role> VlmActor<R> {
    /// An actor calling through `gateway`.
    pub fn new(gateway: Arc<Gateway>, fault: FaultPlan) -> Self {
        Self {
            gateway,
            fault,
            role: PhantomData,
        }
    }
}

impl<R: Role> Actor for VlmActor<R> {
    type Context = Context<Self>;
}

impl<R: Role> Handler<Ask> for VlmActor<R> {
    type Result = ResponseFuture<CallOutcome>;

    fn handle(&mut self, msg: Ask, _ctx: &mut Context<Self>) -> Self::Result {
        let gateway = self.gateway.clone();
        let fault = self.fault.clone();
        let kind = msg.request.kind;
        let span = tracing::info_span!(parent: &msg.parent, "actor.vlm", kind = kind.as_str(),
            role = R::NAME, step = msg.step);
        let fut = async move {
            fault.check(R::NAME, msg.step);
            let started = tokio::time::Instant::now();
            match gateway.call(&msg.request).await {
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
            }
        }
        .instrument(span);
        Box::pin(
            std::panic::AssertUnwindSafe(fut)
                .catch_unwind()
                .map(move |r| match r {
                    Ok(o) => o,
                    Err(p) => CallOutcome {
                        kind,
                        text: Err("the actor panicked".to_owned()),
                        prompt_tokens: 0,
                        completion_tokens: 0,
                        cost_usd: 0.0,
                        latency_s: 0.0,
                        panic: Some(format!(
                            "actor {} panicked: {}",
                            R::NAME,
                            panic_message(&*p)
                        )),
                    },
                }),
        )
    }
}

impl<R: Role> Handler<Stop> for VlmActor<R> {
    type Result = ();

    fn handle(&mut self, _msg: Stop, ctx: &mut Context<Self>) {
        ctx.stop();
    }
}
