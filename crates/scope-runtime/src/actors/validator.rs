//! The Validator actor: owns the episode's [`Validator`] (verdicts, rejection counts, notes).
//! The driver opens each step ([`ValidatorBegin`]: counts and notes start over); the policy
//! actor hands it each snapshot choice ([`ValidateChoice`]), and it replies at once when no
//! validation is needed, or after its validate call with the verdict and the step's notes.

use super::vlm::{VlmCaller, panicked};
use crate::messages::{CallRecord, NewSubtask, Stop, ValidateChoice, ValidatorBegin};
use crate::supervise::ActorError;
use actix::prelude::*;
use scope_agent::step::Need;
use scope_agent::validator::{Validator, ValidatorReply};
use scope_core::config::MethodConfig;
use scope_vlm::Sampling;
use scope_vlm::prompt::PromptSet;
use std::sync::Arc;

const NAME: &str = "validator";

/// The Validator actor of one episode.
#[derive(Debug)]
pub struct ValidatorActor {
    cfg: MethodConfig,
    prompts: Arc<PromptSet>,
    sampling: Sampling,
    validator: Option<Validator>,
    caller: VlmCaller,
}

impl ValidatorActor {
    /// A validator for the method `cfg` calling through `caller`.
    pub fn new(
        cfg: &MethodConfig,
        prompts: Arc<PromptSet>,
        sampling: Sampling,
        caller: VlmCaller,
    ) -> Self {
        Self {
            cfg: cfg.clone(),
            prompts,
            sampling,
            validator: None,
            caller,
        }
    }
}

impl Actor for ValidatorActor {
    type Context = Context<Self>;
}

impl Handler<NewSubtask> for ValidatorActor {
    type Result = ();

    fn handle(&mut self, msg: NewSubtask, _ctx: &mut Context<Self>) {
        match &mut self.validator {
            Some(v) => v.new_subtask(msg.task),
            None => {
                self.validator = Some(Validator::new(
                    &self.cfg,
                    self.prompts.clone(),
                    self.sampling.clone(),
                    msg.task,
                ));
            }
        }
    }
}

impl Handler<ValidatorBegin> for ValidatorActor {
    type Result = ();

    fn handle(&mut self, _msg: ValidatorBegin, _ctx: &mut Context<Self>) {
        if let Some(v) = self.validator.as_mut() {
            v.begin_step();
        }
    }
}

type Reply = Result<(ValidatorReply, Option<CallRecord>), ActorError>;

impl Handler<ValidateChoice> for ValidatorActor {
    type Result = ResponseActFuture<Self, Reply>;

    fn handle(&mut self, msg: ValidateChoice, _ctx: &mut Context<Self>) -> Self::Result {
        let span = tracing::info_span!(parent: &msg.parent, "actor.validator", kind = "choice",
            step = msg.step);
        let ready = |r: Reply| Box::pin(actix::fut::ready(r)) as ResponseActFuture<Self, Reply>;
        let Some(v) = self.validator.as_mut() else {
            return ready(Err(ActorError::Agent(
                "a validation before any subtask".into(),
            )));
        };
        if let Err(e) = span.in_scope(|| v.handle_case(*msg.case)) {
            return ready(Err(ActorError::Agent(e.to_string())));
        }
        if let Some(reply) = v.poll_reply() {
            return ready(Ok((reply, None)));
        }
        let Some(Need::Vlm { id, request }) = v.poll_need() else {
            return ready(Err(ActorError::Agent(
                "the validator has neither a verdict nor a call to make".into(),
            )));
        };
        let call = self.caller.call(NAME, &msg.parent, msg.step, id, request);
        Box::pin(
            actix::fut::wrap_future::<_, Self>(call).map(move |record, act, _ctx| {
                if let Some(e) = panicked(NAME, &record) {
                    return Err(e);
                }
                let v = act.validator.as_mut().ok_or_else(|| {
                    ActorError::Agent("the validator lost its subtask during a call".into())
                })?;
                v.handle_vlm(
                    record.id,
                    record.outcome.text.as_deref().map_err(String::as_str),
                );
                match v.poll_reply() {
                    Some(reply) => Ok((reply, Some(record))),
                    None => Err(ActorError::Agent(
                        "the validator gave no verdict on its call's answer".into(),
                    )),
                }
            }),
        )
    }
}

impl Handler<Stop> for ValidatorActor {
    type Result = ();

    fn handle(&mut self, _msg: Stop, ctx: &mut Context<Self>) {
        ctx.stop();
    }
}
