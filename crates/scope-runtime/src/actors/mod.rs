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

pub mod env;
pub mod frontiers;
pub mod perception;
pub mod vlm;
