//! The SCOPE runtime: the per-episode actor graph (actix) over iceoryx2 zero-copy transport, and
//! the multi-episode scheduler.
//!
//! - [`spec`]: what a run executes (episodes with their world and subtasks).
//! - [`transport`]: iceoryx2 `ipc_threadsafe` publish-subscribe channels for frames, grids and
//!   images, with `repr(C)` headers, explicit sizing and an `AsyncFd` bridge into tokio;
//!   [`wire`]: the runtime's own payload headers.
//! - [`actors`]: Env, Perception, FrontierExtractor, and the agent's PotentialEstimator,
//!   GraphMemory, Policy and Validator, each owning one of `scope-agent`'s machines
//!   ([`actors::agent`] starts those four and holds the step barrier).
//! - [`driver`]: the episode driver (the subtask state machine: it sequences steps and
//!   subtasks, the actors decide).
//! - [`scheduler`]: runs a queue of episodes, serially or concurrently, with supervision.
//! - [`health`]: the run's VLM health guard (a failing endpoint stops the run as failed).
//! - [`run_config`]: one run's configuration, resolved for `scope eval` and the daemon alike,
//!   with the allow-list for what a daemon client may override.
//! - [`record`]: what a run records; [`images`]: VLM images from frames; [`supervise`]: actor
//!   errors, panic containment, fault injection; [`messages`]: the control messages.
//! - [`throughput`]: what the throughput benchmark measures (calls in flight, CPU, memory, the
//!   lower bound); [`projection`]: a full workload's bounds and simulated wall time.
//!
//! How to use it: build [`spec::EpisodeSpec`]s (e.g. [`spec::generated`]), then
//! [`scheduler::run`] them with a [`scheduler::RunPlan`].
#![warn(missing_docs)]

pub mod actors;
pub mod background;
pub mod crops;
pub mod driver;
pub mod health;
pub mod images;
pub mod live;
pub mod messages;
pub mod projection;
pub mod record;
pub mod run_config;
pub mod scheduler;
pub mod spec;
pub mod summary;
pub mod supervise;
pub mod throughput;
pub mod transport;
pub mod wire;
