//! Evaluation over many machines through NATS JetStream (DESIGN.md "Beyond one machine"): the
//! daemon (`scope serve --cluster URL`) turns each planned episode of a run into a work item on
//! a work-queue stream; `scope worker` processes on any machine pull items, run each episode in
//! its own actor runtime and publish its record; the coordinator commits each record to the
//! store and acks it only then, and drops a duplicate (a redelivery after a worker died) by
//! (run, episode, configuration hash), so each episode is in the store exactly once.
//!
//! This crate is the cluster's transport: the names and definitions of the JetStream objects
//! ([`link`]), what crosses them ([`wire`]), the worker ([`worker`]) with the live maps it
//! sends the coordinator's dashboard ([`remote_live`]) and the coordinator's side of the queue
//! ([`coordinator`]); the store commits are the daemon's (crate `scope-serve`).

pub mod coordinator;
mod endpoints;
pub mod images;
pub mod link;
pub mod local;
pub mod remote_live;
pub mod shares;
pub mod trace;
pub mod wire;
pub mod worker;

pub use link::{Link, LinkError, Names};
pub use wire::{ItemSource, LiveFrame, ResultHeader, WireError, WorkItem, WorkerBeat};
