//! # scope-core
//!
//! The bottom layer of SCOPE-rs: the vocabulary every other crate speaks.
//!
//! - [`ids`]: typed identifiers (instances, rooms, scenes, episodes).
//! - [`frame`]: the habitat world frame (y up, metres, camera looking along −z), quaternions with
//!   their component order in the type ([`frame::QuatXyzw`] for GOAT-Bench files,
//!   [`frame::QuatWxyz`] for A-EQA files), poses on nalgebra and the agent/camera pose helpers.
//! - [`camera`]: the pinhole camera model built from a horizontal field of view.
//! - [`config`]: the layered configuration (built-in defaults ← TOML file ← `--set key=value`),
//!   where an unknown key is an error that names it.
//! - [`phase`]: the phases of a step's CPU work as spans, for the per-step profile.
//! - [`world`]: what an agent may ask of a world (render at a pose, geodesics, navigability),
//!   as one trait so an embedded or a Habitat-backed world can sit below everything else.
//!
//! Nothing here does I/O except reading a config file, and nothing depends on an async runtime.
#![warn(missing_docs)]

pub mod camera;
pub mod config;
pub mod frame;
pub mod ids;
pub mod isa;
pub mod phase;
pub mod priors;
pub mod runs;
pub mod world;

pub use camera::PinholeIntrinsics;
pub use config::ScopeConfig;
pub use frame::{Point3, Pose, QuatWxyz, QuatXyzw, Vec3};
pub use ids::{EpisodeId, InstanceId, RoomId, SceneId};
