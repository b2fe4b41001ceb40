//! # scope-agent
//!
//! SCOPE (frontier potentials, a spatio-temporal potential graph, self-reconsideration) on top
//! of a 3D-Mem-style decision policy, as plain logic: every component takes plain inputs and
//! returns plain outputs (a VLM request to make, a parsed result to apply, a decision). The
//! runtime does all I/O. METHOD.md §6–§11 is the specification; every constant is in
//! `[method]` of the config (`scope_core::config::MethodConfig`).
//!
//! - [`graph`]: the potential graph (§7): α-weighted updates within R, decay and damping,
//!   visits, the exploration value E, `policy_value`, a scalar layer for the top-down map.
//! - [`potential`]: the potential estimator (§6): request, rating mapping, aggregation, cache
//!   per (frontier, goal) or per frontier (`reference_cache`).
//! - [`policy`]: prefilter, snapshot filtering, frontier views (image or text) (§8).
//! - [`validator`]: the CONFIRM / REJECT bookkeeping (§9) and the [`validator::Validator`]
//!   state machine that owns it.
//! - [`graph_memory`], [`estimator`], [`policy::Policy`], [`validator::Validator`]: the four
//!   sans-IO state machines that own SCOPE's state, one owner each — the graph, the estimate
//!   cache and potential calls, the decision attempts, the verdicts — each with the
//!   `poll_*` / `handle_*` shape; the runtime runs each in its own actor.
//! - [`step`]: one step of an episode through all four composed in one object ([`Agent`]) —
//!   `start_step`, then `poll_need` (renders, VLM calls) / `handle_render` /
//!   `handle_vlm(now, id, answer)` / `poll_outcome`. No clock, no threads, no network.
//! - [`variants`]: the evaluation's variants (§11) as files in `config/variants/`.
//!
//! ## Variants
//!
//! `scope` (default), `3dmem` (no potentials, graph or validator; 3 attempts), `scope-no-fimg`
//! (frontiers described in text: visible classes, distance, direction), `scope-no-pg` (the
//! policy sees the raw P of the latest estimate), `scope-no-sr` (no validator), and
//! `nearest-frontier` (the nearest frontier is explored; the VLM only recognises the goal among
//! the snapshots, with the nearest frontier as the "keep exploring" option).
//!
//! ## The A-EQA form of SCOPE (our design; the reference released none)
//!
//! - Potentials on frontiers as for GOAT, with the question as the goal
//!   (`scope_vlm::prompt::Goal::question`; `prompts/potential.j2` words the goal as the question
//!   and rates relevance to what would answer it); estimates are cached per (frontier, question).
//! - The decision uses the 3D-Mem A-EQA answer format: `Snapshot i` + `Answer: …`, or
//!   `Frontier i` + a reason, with a confidence; frontiers carry their graph values.
//! - The validator checks whether the chosen snapshot supports the answer: the validate call
//!   carries the question and the proposed answer (`scope_vlm::prompt::EqaClaim`) and
//!   `prompts/validate.j2` asks, in its question branch, whether the picture shows what the
//!   question is about and supports that answer. Rejections are counted per snapshot; the
//!   accept-after-3 rule and the attempt bound apply as for GOAT.
//!
//! ## Why this shape
//!
//! A step needs many VLM calls whose latencies dominate (DESIGN.md): the potential calls of all
//! new frontiers and the prefilter are emitted together, each answer is applied the moment it
//! arrives, and the decision goes out once nothing else is pending. Keeping this a state
//! machine lets the actors stay thin and lets tests drive whole steps with scripted answers in
//! microseconds.
#![warn(missing_docs)]

#[cfg(test)]
mod fixtures;

pub mod estimator;
pub mod graph;
pub mod graph_memory;
pub mod policy;
pub mod potential;
pub mod step;
pub mod validator;
pub mod variants;

pub use graph::{PotentialGraph, Potentials};
pub use step::{Agent, AgentError, CallId, Need, StepInput, StepOutcome, StepReport, Task};
