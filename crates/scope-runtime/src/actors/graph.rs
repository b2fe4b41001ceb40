//! The GraphMemory actor: owns the episode's [`GraphMemory`] (the potential graph). The driver
//! opens each step ([`GraphBegin`]); the potential estimator hands it each estimate as it is
//! known ([`GraphEstimate`]) and closes the phase after its last one ([`GraphClose`]: the
//! estimates are applied in ascending frontier-id order); the policy then asks for the values it
//! shows ([`GraphValues`]); the driver reads values and the scalar layer for the live map and
//! the decision records ([`ViewGraph`]). The estimator's estimates and its close come from one
//! sender, so the mailbox keeps their order, and the estimator tells the policy that the phase
//! is closed only after sending its close, so the policy's ask comes after it.
//!
//! Every handler is a few microseconds of plain logic, run on the actor's arbiter in an
//! `actor.graph` span under the step that caused it.

use crate::messages::{
    GraphBegin, GraphClose, GraphEstimate, GraphValues, GraphView, NewSubtask, Stop, ViewGraph,
};
use actix::prelude::*;
use scope_agent::graph_memory::GraphMemory;
use scope_core::config::MethodConfig;

/// The GraphMemory actor of one episode.
#[derive(Debug)]
pub struct GraphMemoryActor {
    cfg: MethodConfig,
    memory: Option<GraphMemory>,
}

impl GraphMemoryActor {
    /// An actor for the method `cfg`; its memory starts with the first [`NewSubtask`].
    pub fn new(cfg: &MethodConfig) -> Self {
        Self {
            cfg: cfg.clone(),
            memory: None,
        }
    }

    fn memory(&mut self) -> &mut GraphMemory {
        let cfg = &self.cfg;
        self.memory.get_or_insert_with(|| GraphMemory::new(cfg))
    }
}

impl Actor for GraphMemoryActor {
    type Context = Context<Self>;
}

impl Handler<NewSubtask> for GraphMemoryActor {
    type Result = ();

    fn handle(&mut self, _msg: NewSubtask, _ctx: &mut Context<Self>) {
        match &mut self.memory {
            Some(m) => m.new_subtask(),
            None => self.memory = Some(GraphMemory::new(&self.cfg)),
        }
    }
}

impl Handler<GraphBegin> for GraphMemoryActor {
    type Result = ();

    fn handle(&mut self, msg: GraphBegin, _ctx: &mut Context<Self>) {
        let _s = tracing::info_span!(parent: &msg.parent, "actor.graph", kind = "begin",
            step = msg.step, frontiers = msg.frontiers.len())
        .entered();
        self.memory().begin_step(msg.agent_xz, &msg.frontiers);
    }
}

impl Handler<GraphEstimate> for GraphMemoryActor {
    type Result = ();

    fn handle(&mut self, msg: GraphEstimate, _ctx: &mut Context<Self>) {
        let _s = tracing::info_span!(parent: &msg.parent, "actor.graph", kind = "estimate",
            step = msg.step, frontier = msg.estimate.frontier.0)
        .entered();
        self.memory().handle_estimate(msg.estimate);
    }
}

impl Handler<GraphClose> for GraphMemoryActor {
    type Result = ();

    fn handle(&mut self, msg: GraphClose, _ctx: &mut Context<Self>) {
        let _s = tracing::info_span!(parent: &msg.parent, "actor.graph", kind = "close",
            step = msg.step)
        .entered();
        self.memory().handle_close();
    }
}

impl Handler<GraphValues> for GraphMemoryActor {
    type Result = MessageResult<GraphValues>;

    fn handle(&mut self, msg: GraphValues, _ctx: &mut Context<Self>) -> Self::Result {
        let _s = tracing::info_span!(parent: &msg.parent, "actor.graph", kind = "values",
            step = msg.step)
        .entered();
        MessageResult(self.memory().values())
    }
}

impl Handler<ViewGraph> for GraphMemoryActor {
    type Result = MessageResult<ViewGraph>;

    fn handle(&mut self, msg: ViewGraph, _ctx: &mut Context<Self>) -> Self::Result {
        let _s = tracing::info_span!(parent: &msg.parent, "actor.graph", kind = "view",
            points = msg.points.len())
        .entered();
        let graph = self.memory().graph();
        MessageResult(GraphView {
            values: msg
                .points
                .iter()
                .map(|[x, z]| graph.policy_value(*x, *z))
                .collect(),
            layer: if msg.layer {
                graph.scalar_layer()
            } else {
                None
            },
        })
    }
}

impl Handler<Stop> for GraphMemoryActor {
    type Result = ();

    fn handle(&mut self, _msg: Stop, ctx: &mut Context<Self>) {
        ctx.stop();
    }
}
