//! What the agent sees: the camera views of a step, the observation gathered from perception
//! and frontiers, and graph memory's view of the step (decision records, the live map handed
//! to the progress sink).

use super::{Driver, ProgressEvent};
use crate::messages::{DriverEvent, FrontierInfo, Observe, ViewGraph};
use crate::spec::SubtaskSpec;
use crate::supervise::{ActorError, gone};
use scope_agent::policy::MemorySnapshot;
use scope_core::frame::AgentState;
use scope_core::{PinholeIntrinsics, Point3};
use scope_vlm::Image;
use std::sync::Arc;

/// Camera yaw offsets (radians) of `n` views `spacing_deg` apart centred on the heading, in
/// integration order: the side views from left to right, the forward view last.
pub fn view_offsets(n: u32, spacing_deg: f32) -> Vec<f32> {
    let half = (n.saturating_sub(1) / 2) as i32;
    let mut out: Vec<f32> = (-half..=half)
        .filter(|i| *i != 0)
        .map(|i| (i as f32 * spacing_deg).to_radians())
        .collect();
    if n.is_multiple_of(2) && n > 0 {
        out.push(((half + 1) as f32 * spacing_deg).to_radians());
    }
    out.push(0.0);
    out
}

pub(super) struct Observation {
    pub(super) snapshots: Vec<MemorySnapshot>,
    pub(super) forward: Option<Arc<Image>>,
    pub(super) frontiers: Vec<FrontierInfo>,
    pub(super) live: Option<Arc<crate::live::LiveGrid>>,
}

impl Driver<'_> {
    /// Observes the step's views: `first_views` at the first step of a subtask, `views` after.
    pub(super) async fn observe(&mut self, first: bool) -> Result<Observation, ActorError> {
        let cfg = self.cfg();
        let r = &cfg.runtime;
        let (n, spacing) = if first {
            (r.first_views, r.first_view_spacing_deg)
        } else {
            (r.views, r.view_spacing_deg)
        };
        let agent = AgentState {
            position: self.pos,
            yaw_rad: self.yaw,
        };
        let tilt = cfg.agent.camera_tilt_deg.to_radians();
        let poses = view_offsets(n, spacing)
            .into_iter()
            .map(|off| agent.camera_pose(cfg.agent.camera_height_m, off, tilt))
            .collect();
        let k = PinholeIntrinsics::from_hfov(
            cfg.agent.image_width,
            cfg.agent.image_height,
            cfg.agent.hfov_deg,
        )
        .map_err(|e| ActorError::World {
            actor: "driver",
            message: e.to_string(),
        })?;
        let step = self.step;
        let observed = self
            .actors
            .env
            .send(Observe {
                parent: tracing::Span::current(),
                step,
                poses,
                intrinsics: k,
            })
            .await
            .map_err(gone("env"))
            .and_then(|r| r);
        if let Err(e) = observed {
            // A consumer that failed first (its stream loop reported it before dropping its
            // port) is the cause; the renderer's failed send is only the consequence.
            return Err(self.root_cause().unwrap_or(e));
        }
        let (mut perceived, mut fronts, mut live) = (None, None, None);
        while perceived.is_none() || fronts.is_none() {
            match self
                .next_event("the step's perception and frontiers")
                .await?
            {
                DriverEvent::Perceived {
                    step: s,
                    snapshots,
                    forward,
                    map_bytes,
                } if s == step => {
                    self.map_bytes = self.map_bytes.max(map_bytes);
                    perceived = Some((snapshots, forward));
                }
                DriverEvent::Frontiers {
                    step: s,
                    frontiers,
                    live: l,
                } if s == step => {
                    fronts = Some(frontiers);
                    live = l;
                }
                other => tracing::debug!(?other, "event of another step ignored"),
            }
        }
        let (snapshots, forward) = perceived.unwrap_or_default();
        Ok(Observation {
            snapshots,
            forward,
            frontiers: fronts.unwrap_or_default(),
            live,
        })
    }

    /// Graph memory's view of this step, in one ask: its values at the step's frontiers
    /// (`(id, value)`, for the decision records) and, when the step carried a live grid, the
    /// live map drawn with its values and scalar layer, handed to the progress sink.
    pub(super) async fn graph_view(
        &self,
        obs: &Observation,
        sub: &SubtaskSpec,
        traj: &[[f32; 3]],
    ) -> Result<(Vec<(u32, f32)>, Option<Arc<crate::live::LiveMap>>), ActorError> {
        let live = obs.live.clone();
        let mut points: Vec<[f32; 2]> = obs
            .frontiers
            .iter()
            .map(|f| [f.nav_point.x, f.nav_point.z])
            .collect();
        if let Some(grid) = &live {
            points.extend(
                grid.frontiers
                    .iter()
                    .map(|f| [f.nav_point.x, f.nav_point.z]),
            );
        }
        let view = self
            .actors
            .agent
            .graph
            .send(ViewGraph {
                parent: tracing::Span::current(),
                points,
                layer: live.is_some(),
            })
            .await
            .map_err(gone("graph"))?;
        let n = obs.frontiers.len();
        let shown = obs
            .frontiers
            .iter()
            .zip(&view.values)
            .map(|(f, v)| (f.id.0, *v))
            .collect();
        let map = live.map(|grid| {
            scope_core::phase::phase("live_map", || {
                self.build_map(
                    grid,
                    &view.values[n.min(view.values.len())..],
                    view.layer,
                    sub,
                    traj,
                )
            })
        });
        Ok((shown, map))
    }

    /// The live map of this step over `grid` (with graph memory's `values` at its frontiers and
    /// its scalar `layer`), handed to the progress sink.
    fn build_map(
        &self,
        grid: Arc<crate::live::LiveGrid>,
        values: &[f32],
        layer: Option<scope_agent::graph::GraphLayer>,
        sub: &SubtaskSpec,
        traj: &[[f32; 3]],
    ) -> Arc<crate::live::LiveMap> {
        let frontiers = grid
            .frontiers
            .iter()
            .zip(values)
            .map(|(f, v)| crate::live::LiveFrontier {
                id: f.id.0,
                centroid: [f.centroid.x, f.centroid.y, f.centroid.z],
                value: *v,
            })
            .collect();
        let goal = sub.goal.shown().to_owned();
        let map = Arc::new(crate::live::LiveMap {
            episode: self.spec.index,
            step: self.step,
            subtask: sub.index as u32,
            goal,
            grid,
            frontiers,
            layer,
            trajectory: traj.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect(),
            agent: self.pos,
            goal_points: sub.view_points.clone(),
        });
        self.ctx.progress.event(ProgressEvent::Map(map.clone()));
        map
    }
}
