//! The actor runtime (`[runtime]`): scheduling, episode rules, the observation pattern,
//! transport sizing and injected actor failures.

use super::{ConfigError, check, positive, seconds};
use serde::{Deserialize, Serialize};

/// How a run's episodes are scheduled.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Schedule {
    /// Up to `parallel_episodes` episodes at once, every call of a step in flight together.
    Concurrent,
    /// One episode at a time, one VLM call (or render) at a time, in the reference harness's
    /// order: the baseline every speed-up is measured against.
    Serial,
}

/// The actor runtime (crate `scope-runtime`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RuntimeConfig {
    /// Most episodes running at once (`concurrent` schedule).
    pub parallel_episodes: u32,
    /// `"concurrent"` or `"serial"`.
    pub schedule: Schedule,
    /// actix arbiters (threads) the episodes' actors are spread over (0 = one per core, at
    /// least 2).
    pub arbiters: u32,
    /// A subtask succeeds when the geodesic distance from the final position to the nearest goal
    /// view point is below this (metres; METHOD.md §1 uses 1.0, GOAT-Bench's own harness 0.25).
    pub success_distance_m: f32,
    /// Step budget per GOAT subtask: max(`step_budget_min`, `step_budget_area_factor`·√area).
    pub step_budget_min: u32,
    /// Factor on √(navigable area in m²) in the GOAT step budget.
    pub step_budget_area_factor: f32,
    /// Step budget of an A-EQA question.
    pub aeqa_step_budget: u32,
    /// Views observed at the first step of every subtask (centred on the heading; the
    /// reference restarts its step counter per subtask).
    pub first_views: u32,
    /// Spacing of the first-step views (degrees).
    pub first_view_spacing_deg: f32,
    /// Views observed at later steps (the forward view is integrated last).
    pub views: u32,
    /// Spacing of the later views (degrees).
    pub view_spacing_deg: f32,
    /// A frontier is given up after this many steps without getting 0.25 m closer to it.
    pub stall_steps: u32,
    /// A memory target counts as reached within this distance of its observe point (metres).
    pub arrive_distance_m: f32,
    /// The driver gives up on an episode when an awaited frame, grid or snapshot has not arrived
    /// after this long (seconds; a hung actor, never a slow VLM — calls have their own deadline).
    pub event_timeout_s: f64,
    /// Keep the agent's top-down map (occupancy, frontiers, potential layer, trajectory, goal)
    /// after every step: published for dashboards and, at each subtask's end, stored as a PNG
    /// with the subtask for reports (a grid copy a step and one PNG per subtask).
    pub live_map: bool,
    /// Pixels per map cell of the stored agent maps.
    pub map_px_per_cell: u32,
    /// Keep the images of transcripts in the result store: every image sent to the VLM (the
    /// encoded file the backend received, once per run by its SHA-256) and, every step, the
    /// agent's forward view and its top-down map. Off: transcripts keep the prompt text and
    /// the image hashes only (the images are still encoded, to hash what the backend gets).
    pub transcript_images: bool,
    /// iceoryx2 transport sizing.
    pub transport: TransportConfig,
    /// Fault injection for supervision tests (off by default).
    pub fault: RuntimeFaultConfig,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            parallel_episodes: 4,
            schedule: Schedule::Concurrent,
            arbiters: 0,
            success_distance_m: 1.0,
            step_budget_min: 50,
            step_budget_area_factor: 2.0,
            aeqa_step_budget: 50,
            first_views: 7,
            first_view_spacing_deg: 40.0,
            views: 3,
            view_spacing_deg: 60.0,
            stall_steps: 3,
            arrive_distance_m: 0.3,
            event_timeout_s: 600.0,
            live_map: true,
            map_px_per_cell: 2,
            transcript_images: true,
            transport: TransportConfig::default(),
            fault: RuntimeFaultConfig::default(),
        }
    }
}

/// Sizing of the iceoryx2 services of one episode (DESIGN.md: size every service explicitly).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TransportConfig {
    /// Samples a frame subscriber buffers; when full, the publisher (the renderer) waits until
    /// one is taken before it loans the next sample to draw in — nothing is dropped. Every
    /// sample of a 1280² frame channel costs 18 MB of shared memory once touched (a channel
    /// draws into `frame_buffer + 1` of them), so keep this small.
    pub frame_buffer: u32,
    /// Samples a publisher may hold on loan (and a subscriber hold received) at once.
    pub max_loaned: u32,
    /// Samples a grid or image subscriber buffers.
    pub small_buffer: u32,
    /// RLIMIT_NOFILE is raised to at least this at start-up (each iceoryx2 port costs ~4 fds).
    pub fd_limit: u64,
    /// Largest occupancy grid a grid sample holds (cells; 640 000 = 80 m × 80 m at 0.1 m).
    pub max_grid_cells: u32,
}

impl Default for TransportConfig {
    fn default() -> Self {
        Self {
            frame_buffer: 1,
            max_loaned: 1,
            small_buffer: 4,
            fd_limit: 65536,
            max_grid_cells: 640_000,
        }
    }
}

/// Injected failures, to test that an actor failure fails its episode only.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RuntimeFaultConfig {
    /// Index (in the run's queue, from 0) of the episode whose actor panics; -1 = none.
    pub panic_episode: i64,
    /// The actor that panics: `env`, `perception`, `frontiers`, `potential`, `policy`,
    /// `validator` or `driver`.
    pub panic_actor: String,
    /// The step at which it panics.
    pub panic_step: u32,
}

impl Default for RuntimeFaultConfig {
    fn default() -> Self {
        Self {
            panic_episode: -1,
            panic_actor: "perception".to_owned(),
            panic_step: 1,
        }
    }
}

impl RuntimeConfig {
    /// Checks the ranges of every `runtime.*` key.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the first offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check(
            "runtime.parallel_episodes",
            self.parallel_episodes,
            (1..=1024).contains(&self.parallel_episodes),
            "must be in 1..=1024",
        )?;
        positive("runtime.success_distance_m", self.success_distance_m)?;
        positive("runtime.arrive_distance_m", self.arrive_distance_m)?;
        check(
            "runtime.map_px_per_cell",
            self.map_px_per_cell,
            (1..=16).contains(&self.map_px_per_cell),
            "must be in 1..=16",
        )?;
        check(
            "runtime.step_budget_min",
            self.step_budget_min,
            self.step_budget_min >= 1,
            "must be at least 1",
        )?;
        check(
            "runtime.aeqa_step_budget",
            self.aeqa_step_budget,
            self.aeqa_step_budget >= 1,
            "must be at least 1",
        )?;
        check(
            "runtime.first_views",
            self.first_views,
            (1..=36).contains(&self.first_views),
            "must be in 1..=36",
        )?;
        check(
            "runtime.views",
            self.views,
            (1..=36).contains(&self.views),
            "must be in 1..=36",
        )?;
        check(
            "runtime.transport.frame_buffer",
            self.transport.frame_buffer,
            self.transport.frame_buffer >= 1,
            "must be at least 1",
        )?;
        seconds("runtime.event_timeout_s", self.event_timeout_s, false)?;
        check(
            "runtime.transport.max_grid_cells",
            self.transport.max_grid_cells,
            self.transport.max_grid_cells >= 1024,
            "must be at least 1024",
        )?;
        check(
            "runtime.transport.max_loaned",
            self.transport.max_loaned,
            self.transport.max_loaned >= 1,
            "must be at least 1",
        )?;
        check(
            "runtime.transport.small_buffer",
            self.transport.small_buffer,
            self.transport.small_buffer >= 1,
            "must be at least 1",
        )?;
        const ACTORS: [&str; 7] = [
            "env",
            "perception",
            "frontiers",
            "potential",
            "policy",
            "validator",
            "driver",
        ];
        check(
            "runtime.fault.panic_actor",
            &self.fault.panic_actor,
            ACTORS.contains(&self.fault.panic_actor.as_str()),
            "must be one of env, perception, frontiers, potential, policy, validator, driver",
        )?;
        Ok(())
    }
}
