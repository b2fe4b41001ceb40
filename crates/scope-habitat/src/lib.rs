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
//! - [`BridgePool`]: the bridges of a run, one lent per episode in flight, reused per scene,
//!   bounded by `world.habitat.pool_size`, a failed bridge replaced.
//!
//! Everything is in the habitat frame: metres, right-handed, y up; rotations are unit
//! quaternions (`[x, y, z, w]` on the wire), angles radians.
//!
//! # How the evaluation driver uses it
//!
//! `scope eval --world habitat` (`src/cmd/habitat.rs`) lends worlds per episode through a
//! [`BridgePool`] ([`PooledScene`] is the runtime's `WorldSource` of one scene); underneath, one
//! bridge and one world are used like this:
//!
//! ```no_run
//! use scope_core::config::ScopeConfig;
//! use scope_core::world::World;
//! use scope_habitat::{BridgeProcess, BridgeSpawn, Connection, HabitatWorld, SceneSpec, SemanticMode};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let cfg = ScopeConfig::default();
//! // One bridge per episode in flight (at most `world.habitat.pool_size`), each with its own
//! // service prefix; the iceoryx2 prefix is the runtime's transport prefix, so the bridge's
//! // files fall under the runtime's own clean-up of dead processes too.
//! let mut spawn = BridgeSpawn::from_config(&cfg.world.habitat, "scope/run1/bridge0");
//! spawn.options.iceoryx2_prefix = Some("scoped_1234_0".to_owned());
//! let process = BridgeProcess::start(&spawn)?; // HabitatSimMissing, StartFailed, Version, ...
//! let mut spec = SceneSpec::new("/data/hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb");
//! spec.semantic = SemanticMode::On; // GOAT-Bench; A-EQA uses Auto
//! let world = HabitatWorld::load(Connection::Owned(Box::new(process)), &cfg, &spec)?;
//! let area = world.navigable_area_m2(); // the GOAT step budget
//! // ... run the episodes of this scene on `world` (it is `Send + Sync`) ...
//! // Next scene on the same bridge: take the connection back and load again.
//! let conn = world.into_connection()?;
//! # let _ = (area, conn);
//! # Ok(())
//! # }
//! ```
//!
//! A call that fails with [`WorldError::Bridge`](scope_core::world::WorldError::Bridge) (a
//! timeout after `world.habitat.request_timeout_s`, or a dead bridge, whose exit status and
//! stderr tail the message carries) fails only its episode: the driver records the message,
//! drops the world (which stops the process, SIGKILLs it after `stop_grace_s` and removes a
//! killed bridge's iceoryx2 files) and starts a new [`BridgeProcess`], on the same service
//! prefix or a fresh one. `WorldError::Unreachable` and `OffMap` are answers, not failures.
//!
//! Frames: [`HabitatWorld`]'s `render` copies the bridge's sample once into the caller's
//! buffers (the `World` contract, [`BridgeClient::receive_frame`]); a caller that wants no copy
//! at all sends the render itself and keeps the sample, [`BridgeClient::take_frame`] →
//! [`BridgeFrame`], whose planes are read in place.
//!
//! The crate sits beside `scope-sim` (it depends on `scope-core` and iceoryx2 only), so the
//! runtime and the evaluation can pick either world.

pub mod client;
pub mod pool;
pub mod process;
pub mod protocol;
mod resample;
pub mod world;

pub use client::{
    BridgeClient, BridgeError, BridgeFrame, BridgeOptions, FrameInfo, FrameSample, HelloInfo,
    RawReply, check_versions,
};
pub use pool::{BridgePool, PooledScene};
pub use process::{BridgeProcess, BridgeSpawn, cleanup_dead_nodes};
pub use world::{Connection, HabitatWorld, SceneSpec, SemanticMode};
