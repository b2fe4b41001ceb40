//! The layered configuration.
//!
//! A configuration is resolved in three layers, each overriding the one before:
//!
//! 1. the built-in defaults ([`ScopeConfig::default`], mirrored in `config/default.toml`),
//! 2. an optional TOML file (`--config FILE`),
//! 3. `--set section.key=value` overrides, in order (the value is read as a TOML value —
//!    `--set agent.hfov_deg=90`, `--set scene.min_rooms=5` — and as a plain string when it is not
//!    valid TOML; the key is read as a TOML key, so quoted parts and whitespace around dots mean
//!    what they mean in a file, and a table value is merged into the section it names; see
//!    [`parse_override`]).
//!
//! What a run submitted to the daemon by a client may override is [`RUN_OVERRIDABLE`].
//!
//! Every section rejects unknown keys, and the error names the key, the section and the layer it
//! came from. After the layers are merged, [`ScopeConfig::validate`] checks the values (ranges,
//! orderings) and names the offending key. Sections are added by the crates that own the
//! behaviour; every field carries a doc comment with its unit.

mod cluster;
mod layers;
mod map;
mod method;
mod overrides;
mod runtime;
mod service;
#[cfg(test)]
mod tests;
mod vlm;
mod world;

pub use cluster::ClusterConfig;
pub use layers::load_layers;
pub use map::{
    DetectionConfig, DistanceFrom, FrameConfidence, FrontierConfig, MapConfig, PlanningConfig,
    SnapshotConfig,
};
pub use method::{
    ExplorationKind, GraphConfig, MethodConfig, OnExhausted, PolicyConfig, PolicyValue,
    PotentialAggregate, PotentialConfig, PrefilterFallback, UnclearVerdict, ValidatorConfig,
};
pub use overrides::{Override, RUN_OVERRIDABLE, parse_override, run_may_set};
pub use runtime::{RuntimeConfig, RuntimeFaultConfig, Schedule, TransportConfig};
pub use service::{DEFAULT_VARIANTS_DIR, DaemonConfig, EvalConfig, JudgeConfig, TelemetryConfig};
pub use vlm::{
    CassetteMode, FaultConfig, GatewayConfig, ModelPrice, NoiseProfile, NoiseProfileKind,
    OpenAiConfig, SurrogateConfig, VlmBackendKind, VlmConfig, VlmImageFormat,
};
pub use world::{
    AgentConfig, EpisodesConfig, HabitatConfig, NavigationConfig, RenderConfig, RendererKind,
    SceneConfig, WorldConfig,
};

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Errors resolving a configuration. Every variant names where the bad value came from.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The config file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The config file is not valid TOML.
    #[error("config file {path} is not valid TOML: {message}")]
    Syntax {
        /// The file.
        path: PathBuf,
        /// The parser's message (with line and column).
        message: String,
    },
    /// A layer set a key that does not exist or a value of the wrong type.
    #[error("{origin}: key `{key}`: {message}")]
    Field {
        /// Where the value came from: the file path or `--set <arg>`.
        origin: String,
        /// The dotted key path (`agent.hfov_deg`).
        key: String,
        /// What is wrong with it.
        message: String,
    },
    /// A `--set` argument that is not of the form `section.key=value`.
    #[error("--set {arg}: expected `section.key=value`")]
    BadOverride {
        /// The argument as given.
        arg: String,
    },
    /// A value with the right type but outside its allowed range.
    #[error("config key `{key}` = {value}: {message}")]
    Invalid {
        /// The dotted key path.
        key: String,
        /// The offending value, printed.
        value: String,
        /// The rule it breaks.
        message: String,
    },
}

/// The whole configuration of SCOPE-rs, one section per concern.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ScopeConfig {
    /// The agent's body and camera (METHOD.md §1–§2).
    pub agent: AgentConfig,
    /// The navigable grid and geodesics of the embedded simulator.
    pub navigation: NavigationConfig,
    /// The procedural house generator.
    pub scene: SceneConfig,
    /// The renderer's shading.
    pub render: RenderConfig,
    /// The GOAT-style and A-EQA-style episode generators and the dataset loaders.
    pub episodes: EpisodesConfig,
    /// Worlds other than the embedded simulator: the habitat-sim bridge (`[world.habitat]`).
    pub world: WorldConfig,
    /// The VLM boundary: backend, prompts, images, surrogate, gateway, prices (DESIGN.md "The
    /// VLM boundary", METHOD.md §6–§10).
    pub vlm: VlmConfig,
    /// Mapping and memory: voxel volume, frontiers, objects, snapshots, planning (METHOD.md
    /// §3–§5).
    pub map: MapConfig,
    /// The navigation method: potentials, graph, policy, validator, variants (METHOD.md §6–§9,
    /// §11; crate `scope-agent`).
    pub method: MethodConfig,
    /// The actor runtime: scheduling, episode rules, observation pattern, transport, fault
    /// injection (crate `scope-runtime`, METHOD.md §1–§2, DESIGN.md "Actors").
    pub runtime: RuntimeConfig,
    /// Evaluation metrics (crate `scope-eval`, METHOD.md §10).
    pub eval: EvalConfig,
    /// The evaluation daemon `scope serve` (crate `scope-serve`; config/daemon.toml).
    pub daemon: DaemonConfig,
    /// Tracing and metrics exporters: OTLP, histogram buckets (DESIGN.md "Observability").
    pub telemetry: TelemetryConfig,
    /// The evaluation cluster over NATS JetStream: `scope serve --cluster`, `scope worker`
    /// (crate `scope-cluster`).
    pub cluster: ClusterConfig,
}

impl ScopeConfig {
    /// Resolves defaults ← `file` ← `overrides` (each `section.key=value`) and validates the
    /// result.
    ///
    /// # Errors
    /// [`ConfigError`] naming the file, the `--set` argument or the key that is wrong.
    pub fn load(file: Option<&Path>, overrides: &[String]) -> Result<Self, ConfigError> {
        let cfg: Self = load_layers(file, overrides)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks ranges and orderings that types cannot express.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the first offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let a = &self.agent;
        positive("agent.radius_m", a.radius_m)?;
        positive("agent.camera_height_m", a.camera_height_m)?;
        positive("agent.max_hop_m", a.max_hop_m)?;
        check(
            "agent.hfov_deg",
            a.hfov_deg,
            a.hfov_deg > 0.0 && a.hfov_deg < 180.0,
            "must be in (0, 180)",
        )?;
        check(
            "agent.camera_tilt_deg",
            a.camera_tilt_deg,
            a.camera_tilt_deg.abs() < 90.0,
            "must be in (-90, 90)",
        )?;
        check(
            "agent.image_width",
            a.image_width,
            a.image_width > 0,
            "must be at least 1",
        )?;
        check(
            "agent.image_height",
            a.image_height,
            a.image_height > 0,
            "must be at least 1",
        )?;
        let n = &self.navigation;
        positive("navigation.cell_m", n.cell_m)?;
        positive("navigation.snap_radius_m", n.snap_radius_m)?;
        check(
            "navigation.min_island_m2",
            n.min_island_m2,
            n.min_island_m2 >= 0.0,
            "must be >= 0",
        )?;
        check(
            "navigation.obstacle_max_height_m",
            n.obstacle_max_height_m,
            n.obstacle_max_height_m > n.obstacle_min_height_m,
            "must exceed navigation.obstacle_min_height_m",
        )?;
        let h = &self.world.habitat;
        check(
            "world.habitat.python",
            &h.python,
            !h.python.trim().is_empty(),
            "must name a Python interpreter",
        )?;
        seconds(
            "world.habitat.request_timeout_s",
            f64::from(h.request_timeout_s),
            false,
        )?;
        seconds(
            "world.habitat.start_timeout_s",
            f64::from(h.start_timeout_s),
            false,
        )?;
        check(
            "world.habitat.pool_size",
            h.pool_size,
            (1..=64).contains(&h.pool_size),
            "must be in [1, 64]",
        )?;
        seconds(
            "world.habitat.stop_grace_s",
            f64::from(h.stop_grace_s),
            true,
        )?;
        positive("world.habitat.agent_radius_m", h.agent_radius_m)?;
        positive("world.habitat.agent_height_m", h.agent_height_m)?;
        let s = &self.scene;
        positive("scene.min_area_m2", s.min_area_m2)?;
        check(
            "scene.max_area_m2",
            s.max_area_m2,
            s.max_area_m2 >= s.min_area_m2,
            "must be >= scene.min_area_m2",
        )?;
        check(
            "scene.min_rooms",
            s.min_rooms,
            s.min_rooms >= 1,
            "must be at least 1",
        )?;
        check(
            "scene.max_rooms",
            s.max_rooms,
            s.max_rooms >= s.min_rooms,
            "must be >= scene.min_rooms",
        )?;
        positive("scene.min_room_side_m", s.min_room_side_m)?;
        positive("scene.wall_thickness_m", s.wall_thickness_m)?;
        check(
            "scene.wall_height_m",
            s.wall_height_m,
            s.wall_height_m > a.camera_height_m,
            "must exceed agent.camera_height_m",
        )?;
        check(
            "scene.door_width_m",
            s.door_width_m,
            s.door_width_m > 2.0 * a.radius_m && s.door_width_m < s.min_room_side_m,
            "must exceed the agent's diameter and be smaller than scene.min_room_side_m",
        )?;
        check(
            "scene.presence_scale",
            s.presence_scale,
            s.presence_scale >= 0.0,
            "must be >= 0",
        )?;
        check(
            "scene.door_height_m",
            s.door_height_m,
            s.door_height_m > 2.0 * a.radius_m && s.door_height_m < s.wall_height_m,
            "must be above the agent's diameter and below scene.wall_height_m",
        )?;
        positive("scene.door_clearance_m", s.door_clearance_m)?;
        check(
            "scene.hallway_width_m",
            s.hallway_width_m,
            s.hallway_width_m >= s.door_width_m + 0.5,
            "must be at least scene.door_width_m + 0.5",
        )?;
        positive("scene.room_area_min_m2", s.room_area_min_m2)?;
        check(
            "scene.room_area_max_m2",
            s.room_area_max_m2,
            s.room_area_max_m2 >= s.room_area_min_m2,
            "must be >= scene.room_area_min_m2",
        )?;
        check(
            "scene.max_aspect_ratio",
            s.max_aspect_ratio,
            s.max_aspect_ratio >= 1.0,
            "must be at least 1",
        )?;
        check(
            "scene.middle_wall_gap_m",
            s.middle_wall_gap_m,
            s.middle_wall_gap_m >= 0.0,
            "must be >= 0",
        )?;
        check(
            "scene.size_jitter",
            s.size_jitter,
            (0.0..0.5).contains(&s.size_jitter),
            "must be in [0, 0.5)",
        )?;
        unit("scene.extra_door_prob", s.extra_door_prob)?;
        let r = &self.render;
        unit("render.ambient", r.ambient)?;
        unit("render.texture_strength", r.texture_strength)?;
        positive("render.max_range_m", r.max_range_m)?;
        check(
            "render.raster_cylinder_segments",
            r.raster_cylinder_segments,
            (3..=1024).contains(&r.raster_cylinder_segments),
            "must be in [3, 1024]",
        )?;
        let l = r.light_dir;
        check(
            "render.light_dir",
            format!("{l:?}"),
            (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]) > 1e-6,
            "must not be the zero vector",
        )?;
        let e = &self.episodes;
        check(
            "episodes.goat_min_subtasks",
            e.goat_min_subtasks,
            e.goat_min_subtasks >= 1,
            "must be at least 1",
        )?;
        check(
            "episodes.goat_max_subtasks",
            e.goat_max_subtasks,
            e.goat_max_subtasks >= e.goat_min_subtasks,
            "must be >= episodes.goat_min_subtasks",
        )?;
        check(
            "episodes.description_max_words",
            e.description_max_words,
            e.description_max_words >= 5,
            "must be at least 5",
        )?;
        positive("episodes.view_point_radius_m", e.view_point_radius_m)?;
        check(
            "episodes.max_view_points",
            e.max_view_points,
            e.max_view_points >= 1,
            "must be at least 1",
        )?;
        unit("episodes.min_view_coverage", e.min_view_coverage)?;
        positive("episodes.near_relation_m", e.near_relation_m)?;
        unit(
            "episodes.image_goal_min_object_coverage",
            e.image_goal_min_object_coverage,
        )?;
        check(
            "episodes.size_word_ratio",
            e.size_word_ratio,
            e.size_word_ratio > 1.0 && e.size_word_ratio.is_finite(),
            "must be a finite number above 1",
        )?;
        check(
            "episodes.visibility_render_size",
            e.visibility_render_size,
            e.visibility_render_size >= 16,
            "must be at least 16",
        )?;
        check(
            "episodes.view_point_candidates",
            e.view_point_candidates,
            e.view_point_candidates >= 1,
            "must be at least 1",
        )?;
        check(
            "episodes.image_goal_size",
            e.image_goal_size,
            e.image_goal_size >= 16,
            "must be at least 16",
        )?;
        self.vlm.validate()?;
        self.map.validate()?;
        self.method.validate()?;
        self.runtime.validate()?;
        self.eval.validate()?;
        self.daemon.validate()?;
        self.telemetry.validate()?;
        self.cluster.validate()?;
        Ok(())
    }

    /// The resolved configuration as TOML text (what `scope config show` prints and what a run
    /// stores as its config snapshot).
    ///
    /// # Errors
    /// Only if a value cannot be represented in TOML (never for the built-in sections).
    pub fn to_toml(&self) -> Result<String, ConfigError> {
        toml::to_string_pretty(self).map_err(|e| ConfigError::Invalid {
            key: "<root>".into(),
            value: String::new(),
            message: e.to_string(),
        })
    }
}

fn check(
    key: &str,
    value: impl std::fmt::Display,
    ok: bool,
    message: &str,
) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            key: key.into(),
            value: value.to_string(),
            message: message.into(),
        })
    }
}

/// The longest time setting accepted (seconds; ~11.6 days): beyond it a timeout means nothing,
/// and far beyond it a conversion to a `Duration` would panic.
pub const MAX_SECONDS: f64 = 1e6;

/// A time setting: finite, in `(0, MAX_SECONDS]` (`or_zero`: `[0, MAX_SECONDS]`).
fn seconds(key: &str, v: f64, or_zero: bool) -> Result<(), ConfigError> {
    let low_ok = if or_zero { v >= 0.0 } else { v > 0.0 };
    check(
        key,
        v,
        v.is_finite() && low_ok && v <= MAX_SECONDS,
        if or_zero {
            "must be a number of seconds in [0, 1000000]"
        } else {
            "must be a number of seconds in (0, 1000000]"
        },
    )
}

fn positive(key: &str, v: f32) -> Result<(), ConfigError> {
    check(
        key,
        v,
        v.is_finite() && v > 0.0,
        "must be a positive number",
    )
}

fn unit(key: &str, v: f32) -> Result<(), ConfigError> {
    check(key, v, (0.0..=1.0).contains(&v), "must be in [0, 1]")
}
