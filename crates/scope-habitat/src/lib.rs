//! The Rust side of the habitat-sim bridge (issue 15, `docs/bridge.md`).
//!
//! `bridge/` holds a Python server, `python -m scope_habitat serve --service PREFIX`, that owns
//! one `habitat_sim.Simulator` and serves it over iceoryx2 0.10: control requests (JSON bodies
//! under `#[repr(C)]` headers) on the request-response service `PREFIX/ctl`, rendered frames on
//! the publish-subscribe service `PREFIX/frames`. This crate is its client:
//!
//! - [`protocol`]: the wire contract (service names, header layouts, kinds, statuses,
//!   versions).
//! - [`BridgeClient`]: opens a running bridge's services in the documented order, sends
//!   requests with ids and timeouts, turns status codes into typed [`BridgeError`]s, does the
//!   `hello` handshake and copies render frames into the caller's
//!   [`FrameBuffers`](scope_core::world::FrameBuffers).
//! - [`BridgeProcess`]: spawns the bridge with the interpreter of `world.habitat.python`,
//!   waits for its services, reports a failed start with the child's exit code and stderr,
//!   stops it on drop and cleans a killed bridge's shared memory up.
//! - [`HabitatWorld`]: the [`World`](scope_core::world::World) trait over one loaded scene of a
//!   bridge, with the sensor and agent settings of the configuration.
//!
//! Everything is in the habitat frame: metres, right-handed, y up; rotations are unit
//! quaternions (`[x, y, z, w]` on the wire), angles radians.
//!
//! The crate sits beside `scope-sim` (it depends on `scope-core` and iceoryx2 only), so the
//! runtime and the evaluation can pick either world.

pub mod client;
pub mod process;
pub mod protocol;
pub mod world;

pub use client::{
    BridgeClient, BridgeError, BridgeOptions, FrameInfo, HelloInfo, RawReply, check_versions,
};
pub use process::{BridgeProcess, BridgeSpawn, cleanup_dead_nodes};
pub use world::{Connection, HabitatWorld, SceneSpec, SemanticMode};
