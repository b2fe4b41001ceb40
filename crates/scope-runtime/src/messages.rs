//! The small control messages between an episode's actors (actix messages), grouped by
//! direction. Bulk data — frames, occupancy grids, frontier snapshot frames — travels over
//! iceoryx2 (see [`crate::transport`]); what the driver needs back from those streams arrives
//! as [`DriverEvent`]s on its inbox.
//!
//! Every request from the driver carries `parent`, the driver's current span (a step, or the
//! subtask between steps): actix runs handlers on other arbiters, where the driver's span is
//! not current, so each handler opens its `actor.*` span under the carried one.

use crate::supervise::ActorError;
use scope_agent::graph_memory::Estimate;
use scope_agent::policy::{DetectedClass, MemorySnapshot};
use scope_agent::step::{CallId, StepInput, StepReport, Task};
use scope_agent::validator::{ValidationCase, ValidatorReply};
use scope_core::world::MoveOutcome;
use scope_core::{InstanceId, PinholeIntrinsics, Point3, Pose};
use scope_map::FrontierId;
use scope_sim::episodes::ImageGoal;
use scope_vlm::{CallKind, Image};
use std::collections::BTreeMap;
use std::sync::Arc;

// ---- driver → env ---------------------------------------------------------------------------

/// Render the step's views into the frame channel (one sample per view, forward last).
#[derive(Debug, actix::Message)]
#[rtype(result = "Result<(), ActorError>")]
pub struct Observe {
    /// The driver's span the handler's `actor.*` span nests under.
    pub parent: tracing::Span,
    /// The step.
    pub step: u32,
    /// Camera poses `world_from_camera`, in integration order.
    pub poses: Vec<Pose>,
    /// Camera intrinsics.
    pub intrinsics: PinholeIntrinsics,
}

/// Render a frontier snapshot into the snapshot channel (`view` = the frontier id).
#[derive(Debug, actix::Message)]
#[rtype(result = "Result<(), ActorError>")]
pub struct RenderFrontier {
    /// The driver's span the handler's `actor.*` span nests under.
    pub parent: tracing::Span,
    /// The step.
    pub step: u32,
    /// The frontier.
    pub frontier: FrontierId,
    /// Camera pose `world_from_camera`.
    pub pose: Pose,
}

/// Render a goal picture (image goals); returned directly (once per subtask).
#[derive(Debug, actix::Message)]
#[rtype(result = "Result<Arc<Image>, ActorError>")]
pub struct RenderGoal {
    /// The driver's span the handler's `actor.*` span nests under.
    pub parent: tracing::Span,
    /// Subtask index (keys the image id).
    pub subtask: u32,
    /// Where the picture was taken.
    pub goal: ImageGoal,
}

/// Move the agent towards `to` by at most `max_hop_m`.
#[derive(Debug, actix::Message)]
#[rtype(result = "Result<MoveOutcome, ActorError>")]
pub struct Move {
    /// The driver's span the handler's `actor.*` span nests under.
    pub parent: tracing::Span,
    /// The step.
    pub step: u32,
    /// From (floor point, metres, habitat frame).
    pub from: Point3,
    /// Towards.
    pub to: Point3,
    /// Longest hop (metres).
    pub max_hop_m: f32,
}

/// Ground-truth geodesic distance from `from` to the nearest of `targets` (metres), for
/// scoring only; `None` when unreachable.
#[derive(Debug, actix::Message)]
#[rtype(result = "Result<Option<f32>, ActorError>")]
pub struct Geodesic {
    /// The driver's span the handler's `actor.*` span nests under.
    pub parent: tracing::Span,
    /// From.
    pub from: Point3,
    /// Targets.
    pub targets: Vec<Point3>,
    /// Whether the answer is only wanted later (a subtask's start distance, read when it ends):
    /// then it is worked out on the low-priority [`crate::background`] pool, with the CPU the
    /// episodes' steps leave, instead of beside them.
    pub later: bool,
}

// ---- driver → perception --------------------------------------------------------------------

/// Where the driver wants to go.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PlanTarget {
    /// A floor point (a frontier's navigation point).
    Point(Point3),
    /// A remembered object: go to its observe point.
    Object(InstanceId),
}

/// The next hop towards a target, planned on the agent's own map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hop {
    /// The hop's end (floor point).
    pub to: Point3,
    /// Path length left from the agent to the goal (metres).
    pub remaining_m: f32,
    /// The goal point of the plan.
    pub goal: Point3,
}

/// Plan the next hop towards a target; `None` when it cannot be reached on the map.
#[derive(Debug, actix::Message)]
#[rtype(result = "Result<Option<Hop>, ActorError>")]
pub struct PlanHop {
    /// The driver's span the handler's `actor.*` span nests under.
    pub parent: tracing::Span,
    /// The step.
    pub step: u32,
    /// The agent (floor point).
    pub from: Point3,
    /// The target.
    pub target: PlanTarget,
    /// Longest hop (metres).
    pub max_hop_m: f32,
}

/// The agent moved: mark cells near it explored.
#[derive(Debug, actix::Message)]
#[rtype(result = "Result<usize, ActorError>")]
pub struct Moved {
    /// The driver's span the handler's `actor.*` span nests under.
    pub parent: tracing::Span,
    /// The new floor position.
    pub position: Point3,
}

// ---- driver → graph memory / potential / policy / validator ---------------------------------

/// The next subtask's goal (to graph memory, the estimator, the policy and the validator).
#[derive(Clone, Debug, actix::Message)]
#[rtype(result = "()")]
pub struct NewSubtask {
    /// The task.
    pub task: Task,
}

/// A step begins (to graph memory, from the estimator before anything else of its phase): a
/// visit at the agent's position, and the step's frontiers with their floor positions `(x, z)`
/// (metres, habitat frame).
#[derive(Debug, actix::Message)]
#[rtype(result = "()")]
pub struct GraphBegin {
    /// The driver's span the handler's `actor.*` span nests under.
    pub parent: tracing::Span,
    /// The step.
    pub step: u32,
    /// The agent's floor position `(x, z)`.
    pub agent_xz: [f32; 2],
    /// The step's frontiers and their floor positions.
    pub frontiers: Vec<(FrontierId, [f32; 2])>,
}

/// The graph's values at floor points `(x, z)` (metres, habitat frame), and its scalar layer
/// when asked, for the live map and the decision records.
#[derive(Debug, actix::Message)]
#[rtype(result = "GraphView")]
pub struct ViewGraph {
    /// The driver's span the handler's `actor.*` span nests under.
    pub parent: tracing::Span,
    /// Where the values are wanted.
    pub points: Vec<[f32; 2]>,
    /// Whether the scalar layer is wanted too.
    pub layer: bool,
}

/// The reply to [`ViewGraph`].
#[derive(Clone, Debug, Default)]
pub struct GraphView {
    /// The policy value at each point, in order.
    pub values: Vec<f32>,
    /// The node values as a dense grid (when asked and the graph has nodes).
    pub layer: Option<scope_agent::graph::GraphLayer>,
}

/// Start a step's estimate phase (to the potential estimator): `frontiers` with their
/// snapshots, and the camera pose to render each one without a snapshot from. The estimator
/// opens the step at graph memory ([`GraphBegin`]) before anything else. Replied to when the
/// phase is settled — every estimate handed to graph memory and its phase closed — with the
/// phase's calls.
#[derive(Debug, actix::Message)]
#[rtype(result = "Result<Vec<CallRecord>, ActorError>")]
pub struct EstimateStep {
    /// The driver's span the handler's `actor.*` span nests under.
    pub parent: tracing::Span,
    /// The step.
    pub step: u32,
    /// The agent's floor position `(x, z)` (metres, habitat frame), for graph memory's visit.
    pub agent_xz: [f32; 2],
    /// The step's frontiers, their floor positions `(x, z)` and snapshots, if rendered.
    pub frontiers: Vec<(FrontierId, [f32; 2], Option<Arc<Image>>)>,
    /// Camera poses `world_from_camera` for the frontiers without a snapshot.
    pub render_poses: Vec<(FrontierId, Pose)>,
}

/// A frontier snapshot the driver received during the estimate phase (to the estimator and
/// the policy).
#[derive(Clone, Debug, actix::Message)]
#[rtype(result = "()")]
pub struct FrontierRendered {
    /// The step.
    pub step: u32,
    /// The frontier.
    pub frontier: FrontierId,
    /// Its image (`None`: it could not be made).
    pub image: Option<Arc<Image>>,
    /// What the agent's detector found in it.
    pub detected: Vec<DetectedClass>,
}

/// Start a step's decision (to the policy, which first opens the step at the validator:
/// [`ValidatorBegin`]). Replied to with the step's report and the calls of its decision chain
/// (the validator's included) once it is decided.
#[derive(Debug, actix::Message)]
#[rtype(result = "Result<PolicyReport, ActorError>")]
pub struct PolicyStart {
    /// The driver's span the handler's `actor.*` span nests under.
    pub parent: tracing::Span,
    /// The step.
    pub step: u32,
    /// Virtual time of the step (seconds), stamped on the decision records.
    pub now_s: f64,
    /// The step's inputs.
    pub input: StepInput,
    /// Hold the policy's calls until [`EstimatesClosed`] (the `serial` schedule: one call at a
    /// time, the estimate phase first).
    pub hold: bool,
}

/// The step's report from the policy, with its calls.
#[derive(Debug)]
pub struct PolicyReport {
    /// The decision and its records.
    pub report: StepReport,
    /// The prefilter, decision and validation calls.
    pub calls: Vec<CallRecord>,
}

/// The step's estimate phase is closed (to the policy, from the estimator right after it sent
/// graph memory its close): the policy may ask graph memory for its values ([`GraphValues`]).
#[derive(Debug, actix::Message)]
#[rtype(result = "()")]
pub struct EstimatesClosed {
    /// The step.
    pub step: u32,
}

/// A step begins (to the validator, from the policy before its first choice): rejection counts
/// and notes start over.
#[derive(Debug, actix::Message)]
#[rtype(result = "()")]
pub struct ValidatorBegin {
    /// The step.
    pub step: u32,
}

// ---- estimator → graph memory → policy → validator ------------------------------------------

/// One estimate of the step (to graph memory, from the estimator, in any order).
#[derive(Debug, actix::Message)]
#[rtype(result = "()")]
pub struct GraphEstimate {
    /// The estimator's step span.
    pub parent: tracing::Span,
    /// The step.
    pub step: u32,
    /// The estimate.
    pub estimate: Estimate,
}

/// The step's estimate phase is over (to graph memory, from the estimator after its last
/// estimate): the estimates are applied in ascending frontier-id order.
#[derive(Debug, actix::Message)]
#[rtype(result = "()")]
pub struct GraphClose {
    /// The estimator's step span.
    pub parent: tracing::Span,
    /// The step.
    pub step: u32,
}

/// The values the policy shows next to the step's frontiers (to graph memory, from the policy
/// once the phase is closed; none without potentials).
#[derive(Debug, actix::Message)]
#[rtype(result = "BTreeMap<FrontierId, Option<f32>>")]
pub struct GraphValues {
    /// The policy's step span.
    pub parent: tracing::Span,
    /// The step.
    pub step: u32,
}

/// A choice to validate (to the validator, from the policy). Replied to with the verdict and
/// the validate call, if one was made.
#[derive(Debug, actix::Message)]
#[rtype(result = "Result<(ValidatorReply, Option<CallRecord>), ActorError>")]
pub struct ValidateChoice {
    /// The policy's step span.
    pub parent: tracing::Span,
    /// The step.
    pub step: u32,
    /// The choice.
    pub case: Box<ValidationCase>,
}

/// One VLM call as an actor made it: its place in the step's order, what was sent (its
/// transcript and cassette key) and what came back.
#[derive(Clone, Debug)]
pub struct CallRecord {
    /// The call's id.
    pub id: CallId,
    /// What came back.
    pub outcome: CallOutcome,
    /// The prompt text with image placeholders and the encoded images the backend received.
    pub transcript: scope_vlm::transcript::Transcript,
    /// The request hash (the cassette key), when the run has a cassette.
    pub request_hash: Option<scope_vlm::request::RequestHash>,
}

/// What a VLM call came back with.
#[derive(Clone, Debug)]
pub struct CallOutcome {
    /// The call kind.
    pub kind: CallKind,
    /// The answer text, or why the call failed for good (after the gateway's retries).
    pub text: Result<String, String>,
    /// Prompt tokens.
    pub prompt_tokens: u32,
    /// Completion tokens.
    pub completion_tokens: u32,
    /// Cost (USD).
    pub cost_usd: f64,
    /// Latency, waits included (seconds).
    pub latency_s: f64,
    /// A panic in the actor (fails the episode).
    pub panic: Option<String>,
}

// ---- every actor ----------------------------------------------------------------------------

/// Stop the actor (the episode is over).
#[derive(Debug, actix::Message)]
#[rtype(result = "()")]
pub struct Stop;

// ---- perception / frontiers → driver (inbox) ------------------------------------------------

/// One tracked frontier as the driver needs it.
#[derive(Clone, Debug)]
pub struct FrontierInfo {
    /// Stable id.
    pub id: FrontierId,
    /// Centroid (floor point).
    pub centroid: Point3,
    /// Navigation point (floor point).
    pub nav_point: Point3,
    /// Where its snapshot is taken from (floor point) and facing which way (radians).
    pub view_from: (Point3, f32),
    /// Its snapshot, once rendered.
    pub image: Option<Arc<Image>>,
    /// What the agent's detector found in the snapshot (empty until it is rendered).
    pub detected: Vec<DetectedClass>,
}

/// What the perception and frontier actors tell the driver.
#[derive(Debug)]
pub enum DriverEvent {
    /// Every view of a step is integrated and detected.
    Perceived {
        /// The step.
        step: u32,
        /// Memory snapshots (with images).
        snapshots: Vec<MemorySnapshot>,
        /// The forward view.
        forward: Option<Arc<Image>>,
        /// Heap bytes of the map and memory now.
        map_bytes: usize,
    },
    /// The frontiers after a step's occupancy grid.
    Frontiers {
        /// The step.
        step: u32,
        /// Every current frontier.
        frontiers: Vec<FrontierInfo>,
        /// The grid and frontiers for the live map (`runtime.live_map` only).
        live: Option<Arc<crate::live::LiveGrid>>,
    },
    /// A frontier snapshot arrived.
    FrontierImage {
        /// The frontier.
        frontier: FrontierId,
        /// Its image (`None`: it could not be made).
        image: Option<Arc<Image>>,
        /// What the agent's detector found in it.
        detected: Vec<DetectedClass>,
    },
    /// An actor's stream loop failed; the episode fails.
    Failed(ActorError),
}
