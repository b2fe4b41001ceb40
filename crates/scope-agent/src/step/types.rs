//! The public inputs and outputs of a step: the task, the needs a step hands the driver, the
//! step's input, its decision records and its outcome.

#[cfg(doc)]
use super::Agent;
use crate::policy::{FrontierInput, MemorySnapshot};
use scope_core::InstanceId;
use scope_map::FrontierId;
use scope_vlm::parse::Verdict;
use scope_vlm::prompt::{Goal, PromptError};
use scope_vlm::{Image, VlmRequest};
use std::sync::Arc;

/// Errors of the agent layer.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// A prompt template failed to render (templates are checked at start-up, so this is a
    /// prompt shape the checks did not cover).
    #[error("cannot build a VLM request: {0}")]
    Prompt(#[from] PromptError),
}

/// What a subtask is about.
#[derive(Clone, Debug)]
pub enum Task {
    /// A GOAT subtask.
    Goat(Goal),
    /// An A-EQA question.
    Eqa(EqaTask),
}

impl Task {
    /// The goal the prefilter and potential prompts name (A-EQA: the question itself, which
    /// `prompts/potential.j2` words as the goal).
    pub fn goal(&self) -> Goal {
        match self {
            Task::Goat(g) => g.clone(),
            Task::Eqa(q) => Goal::question(&q.question),
        }
    }
}

/// An A-EQA question.
#[derive(Clone, Debug)]
pub struct EqaTask {
    /// The question.
    pub question: String,
    /// The reference answer (surrogate grounding only).
    pub grounding_answer: Option<String>,
    /// Instances whose sight answers it (surrogate grounding only).
    pub grounding_instances: Vec<InstanceId>,
}

/// The id of one call or render a step asked for. It is also the call's place in the step's
/// canonical order — renders, then potential calls by frontier and attempt, then the prefilter,
/// then the decision chain (decisions and validations in turn) — which does not depend on
/// which call returned first, so a step's exchanges are recorded in the same order under any
/// schedule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CallId {
    /// The render of a frontier's snapshot (estimate phase; not a VLM call).
    Render(FrontierId),
    /// A potential call of a frontier (estimate phase).
    Potential {
        /// The frontier.
        frontier: FrontierId,
        /// The attempt, from 1 (a malformed answer is re-asked).
        attempt: u32,
    },
    /// The class prefilter (estimate phase).
    Prefilter,
    /// The n-th call of the step's decision chain, from 0: decision and validation calls get
    /// consecutive numbers in the order the policy makes them.
    Chain(u32),
}

/// `render f3`, `potential f3 #1`, `prefilter`, `chain 0`: how transcripts name a call.
impl std::fmt::Display for CallId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CallId::Render(id) => write!(f, "render f{}", id.0),
            CallId::Potential { frontier, attempt } => {
                write!(f, "potential f{} #{attempt}", frontier.0)
            }
            CallId::Prefilter => f.write_str("prefilter"),
            CallId::Chain(n) => write!(f, "chain {n}"),
        }
    }
}

/// What a step needs from the driver.
#[derive(Debug)]
pub enum Need {
    /// Render the snapshot of a frontier that has none (facing it from the agent's position)
    /// and pass it to [`Agent::handle_render`].
    Render {
        /// The id to answer with.
        id: CallId,
        /// The frontier.
        frontier: FrontierId,
    },
    /// Make a VLM call and pass the answer text (or the failure) to [`Agent::handle_vlm`].
    Vlm {
        /// The id to answer with.
        id: CallId,
        /// The request.
        request: Box<VlmRequest>,
    },
}

/// The inputs of one step.
#[derive(Clone, Debug)]
pub struct StepInput {
    /// The agent's floor position `(x, z)` (metres, habitat frame).
    pub agent_xz: [f32; 2],
    /// The agent's heading (radians; 0 looks along −z).
    pub agent_yaw_rad: f32,
    /// The current forward view.
    pub forward: Option<Arc<Image>>,
    /// Memory snapshots.
    pub snapshots: Vec<MemorySnapshot>,
    /// Current frontiers (stable ids).
    pub frontiers: Vec<FrontierInput>,
}

/// What a decision call chose, as recorded.
#[derive(Clone, Debug, PartialEq)]
pub enum RecordedChoice {
    /// A frontier.
    Frontier(FrontierId),
    /// A snapshot object (GOAT) or a snapshot with an answer (A-EQA: `instance` is None).
    Snapshot {
        /// Index into the step's input snapshots.
        snapshot: usize,
        /// The chosen object (GOAT).
        instance: Option<InstanceId>,
        /// The answer (A-EQA).
        answer: Option<String>,
    },
    /// The answer could not be used.
    Malformed(String),
}

/// One decision attempt of a step.
#[derive(Clone, Debug, PartialEq)]
pub struct DecisionRecord {
    /// Attempt number, from 1.
    pub attempt: u32,
    /// Virtual time the answer was handled (seconds).
    pub at_s: f64,
    /// The choice.
    pub choice: RecordedChoice,
    /// Stated confidence in [0, 100], if any.
    pub confidence: Option<f32>,
    /// The model's reason.
    pub reason: String,
    /// The validator's verdict on it, if it was validated.
    pub verdict: Option<Verdict>,
}

/// Why a subtask ends without a target.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EndReason {
    /// Every decision attempt was malformed.
    AttemptsExhausted,
    /// No snapshot and no frontier to choose from.
    NoOptions,
    /// The attempts ran out right after a rejection and `on_exhausted = "stop"` (the reference
    /// code returns no choice then).
    RejectedAtLimit,
}

/// The decision of a step.
#[derive(Clone, Debug, PartialEq)]
pub enum StepOutcome {
    /// Explore this frontier.
    Frontier {
        /// The frontier.
        id: FrontierId,
        /// Stated confidence.
        confidence: Option<f32>,
    },
    /// Go to this object; reaching it ends the subtask (GOAT).
    Object {
        /// The object.
        instance: InstanceId,
        /// Index into the step's input snapshots.
        snapshot: usize,
        /// Stated confidence.
        confidence: Option<f32>,
        /// Executed at the attempt limit after a rejection.
        forced: bool,
    },
    /// Answer the question from this snapshot (A-EQA).
    Answer {
        /// Index into the step's input snapshots.
        snapshot: usize,
        /// The answer.
        answer: String,
        /// Stated confidence.
        confidence: Option<f32>,
        /// Executed at the attempt limit after a rejection.
        forced: bool,
    },
    /// End the subtask where the agent stands (success is still judged by distance).
    End(EndReason),
}

/// A step's result with its decision records.
#[derive(Clone, Debug, PartialEq)]
pub struct StepReport {
    /// The decision.
    pub outcome: StepOutcome,
    /// Every decision attempt, in order.
    pub decisions: Vec<DecisionRecord>,
    /// VLM calls made in the step.
    pub vlm_calls: u32,
}
