//! Live top-down maps of running episodes, for dashboards: after every step the driver can
//! publish a [`LiveMap`] (the agent's occupancy grid and frontiers as the FrontierExtractor saw
//! them, the potential graph's exploration values, the trajectory, the agent and the goal) through
//! [`crate::driver::ProgressEvent::Map`]. Only produced when `runtime.live_map` is on.
//!
//! Every step the driver also publishes a [`StepSight`]: the forward view, the frontiers'
//! pictures with their values and the step's last decision prompt and answer, for the
//! dashboard's episode view.

use scope_agent::graph::GraphLayer;
use scope_core::Point3;
use scope_map::topdown::{ScalarLayer, TopDownLayers, encode_png, render_topdown};
use scope_map::{Frontier, MapError, OccupancyGrid};
use std::sync::Arc;

/// The FrontierExtractor's view of one step: the grid and the tracked frontiers (without their
/// snapshot images).
#[derive(Clone, Debug)]
pub struct LiveGrid {
    /// The occupancy grid of the step (habitat frame, metres).
    pub occupancy: OccupancyGrid,
    /// The current frontiers.
    pub frontiers: Vec<Frontier>,
}

/// One frontier as the dashboard lists it.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct LiveFrontier {
    /// Stable id (the number drawn on the map).
    pub id: u32,
    /// Centroid `[x, y, z]` (habitat frame, metres).
    pub centroid: [f32; 3],
    /// The policy's value of the frontier after this step (the potential graph at its centroid).
    pub value: f32,
}

/// A live map of one episode after one step.
#[derive(Clone, Debug)]
pub struct LiveMap {
    /// Queue index of the episode.
    pub episode: u32,
    /// Global step of the episode.
    pub step: u32,
    /// Subtask index.
    pub subtask: u32,
    /// The goal as text (category, description or question).
    pub goal: String,
    /// The grid and frontiers.
    pub grid: Arc<LiveGrid>,
    /// The frontiers with their values, in id order.
    pub frontiers: Vec<LiveFrontier>,
    /// The potential graph's exploration values (None while the graph is empty).
    pub layer: Option<GraphLayer>,
    /// The agent's positions in this subtask (habitat frame, metres).
    pub trajectory: Vec<Point3>,
    /// The agent's position now.
    pub agent: Point3,
    /// Goal view points (drawn as objects; empty for questions).
    pub goal_points: Vec<Point3>,
}

impl LiveMap {
    /// The map as a PNG with `px_per_cell` pixels per grid cell.
    ///
    /// # Errors
    /// [`MapError`] when PNG encoding fails.
    pub fn render_png(&self, px_per_cell: u32) -> Result<Vec<u8>, MapError> {
        let scalar = self.layer.as_ref().map(|l| {
            let (lo, hi) = l
                .values
                .iter()
                .filter(|v| v.is_finite())
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), v| {
                    (a.min(*v), b.max(*v))
                });
            let range = if lo.is_finite() && hi > lo {
                (lo, hi)
            } else {
                (0.0, 1.0)
            };
            ScalarLayer {
                origin_xz: l.origin_xz,
                cell_m: l.cell_m,
                width: l.width,
                depth: l.depth,
                values: &l.values,
                range,
                alpha: 0.45,
            }
        });
        let img = render_topdown(
            &TopDownLayers {
                occupancy: &self.grid.occupancy,
                frontiers: &self.grid.frontiers,
                objects: &self.goal_points,
                trajectory: &self.trajectory,
                agent: Some(self.agent),
                scalar,
            },
            px_per_cell,
        );
        encode_png(&img)
    }
}

/// One frontier of a step as the episode view shows it: its picture and its value.
#[derive(Clone, Debug)]
pub struct SightFrontier {
    /// Stable id.
    pub id: u32,
    /// Its snapshot, once rendered.
    pub image: Option<Arc<scope_vlm::Image>>,
    /// Graph memory's value at it after the step (the value the policy was shown).
    pub value: f32,
}

/// The step's last decision call: the prompt as sent and what came back.
#[derive(Clone, Debug)]
pub struct SightDecision {
    /// Call kind (`decision-goat`, `decision-eqa`).
    pub kind: String,
    /// The prompt text with image placeholders.
    pub prompt: String,
    /// The images of the prompt, in order (`<image n>` is the `n`-th); empty when the run does
    /// not keep transcript images.
    pub images: Vec<Arc<scope_vlm::encode::EncodedImage>>,
    /// The answer text, or `error: <why>`.
    pub answer: String,
}

/// What the agent saw and asked at one step, for the dashboard's episode view (published with
/// [`crate::driver::ProgressEvent::Sight`] every step; images stay raw until a viewer asks).
#[derive(Clone, Debug)]
pub struct StepSight {
    /// Queue index of the episode.
    pub episode: u32,
    /// Subtask index.
    pub subtask: u32,
    /// Global step of the episode.
    pub step: u32,
    /// The goal as text (category, description or question).
    pub goal: String,
    /// The forward view of the step.
    pub view: Option<Arc<scope_vlm::Image>>,
    /// The step's frontiers with their pictures and values, in id order.
    pub frontiers: Vec<SightFrontier>,
    /// The step's last decision call (None at a step that walked to a chosen target).
    pub decision: Option<SightDecision>,
}
