//! What a run records: one [`SubtaskRecord`] per subtask (with its trajectory and decisions), one
//! [`EpisodeRecord`] per episode (finished or failed, with the reason), and the VLM accounting
//! of each. These are the rows the results directory (JSON lines) and the result store keep.

use crate::spec::{Benchmark, GoalKindTag};
use scope_vlm::CallKind;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// VLM accounting of a subtask or an episode.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct VlmUsage {
    /// Calls made, by kind (`potential`, `decision-goat`...).
    pub calls: BTreeMap<String, u32>,
    /// Calls that failed for good (after the gateway's retries), by kind.
    pub failed: BTreeMap<String, u32>,
    /// Prompt tokens.
    pub prompt_tokens: u64,
    /// Completion tokens.
    pub completion_tokens: u64,
    /// Cost (USD, from the price table).
    pub cost_usd: f64,
    /// Sum of the calls' latencies (seconds, waits included).
    pub latency_s: f64,
    /// The VLM critical path (seconds): per step, the longest call of the estimate phase
    /// (potentials and prefilter run together) plus the decision and validation calls, which
    /// run one after the other; summed over steps.
    #[serde(default)]
    pub critical_s: f64,
}

impl VlmUsage {
    /// Counts one call.
    pub fn add_call(&mut self, kind: CallKind, ok: bool) {
        *self.calls.entry(kind.as_str().to_owned()).or_insert(0) += 1;
        if !ok {
            *self.failed.entry(kind.as_str().to_owned()).or_insert(0) += 1;
        }
    }

    /// Adds another account to this one.
    pub fn merge(&mut self, o: &VlmUsage) {
        for (k, v) in &o.calls {
            *self.calls.entry(k.clone()).or_insert(0) += v;
        }
        for (k, v) in &o.failed {
            *self.failed.entry(k.clone()).or_insert(0) += v;
        }
        self.prompt_tokens += o.prompt_tokens;
        self.completion_tokens += o.completion_tokens;
        self.cost_usd += o.cost_usd;
        self.latency_s += o.latency_s;
        self.critical_s += o.critical_s;
    }

    /// Total calls.
    pub fn total_calls(&self) -> u32 {
        self.calls.values().sum()
    }
}

/// How a subtask ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SubtaskEnd {
    /// The agent reached the memory target it chose.
    Reached,
    /// The agent answered the question (A-EQA).
    Answered,
    /// The step budget ran out.
    Budget,
    /// Every decision attempt of a step was malformed.
    AttemptsExhausted,
    /// Nothing left to choose from.
    NoOptions,
    /// The decision attempts ran out right after a rejection (`on_exhausted = "stop"`).
    RejectedAtLimit,
    /// The planner could not reach the chosen target on the agent's map.
    Unreachable,
}

/// One decision of a step, as recorded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DecisionRow {
    /// The step.
    pub step: u32,
    /// Attempt within the step, from 1.
    pub attempt: u32,
    /// `frontier 3`, `object 17 (snapshot 2)`, `answer (snapshot 1)`, `malformed: ...`.
    pub choice: String,
    /// Stated confidence in [0, 100].
    pub confidence: Option<f32>,
    /// The validator's verdict (`confirm`, `reject`, `unclear`).
    pub verdict: Option<String>,
    /// The model's reason.
    pub reason: String,
    /// The potentials shown: `(frontier id, policy value)` of every current frontier when the
    /// decision was made — the values the decision prompt lists next to the frontiers it shows.
    #[serde(default)]
    pub potentials: Vec<(u32, f32)>,
}

/// One subtask's result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubtaskRecord {
    /// Episode queue index.
    pub episode_index: u32,
    /// Episode id.
    pub episode_id: String,
    /// Scene.
    pub scene: String,
    /// Subtask index within the episode.
    pub subtask: usize,
    /// Goal type.
    pub goal_type: GoalKindTag,
    /// Goal category (GOAT) or the question (A-EQA).
    pub goal: String,
    /// Success (GOAT): geodesic to the nearest goal view point < the success distance. `None`
    /// when the goal is unreachable from the subtask start (excluded from SR/SPL, counted).
    pub success: Option<bool>,
    /// SPL (GOAT): success · d_gt / max(d_gt, path). `None` when unreachable.
    pub spl: Option<f64>,
    /// Geodesic from the subtask start to the nearest goal view point (metres).
    pub d_gt_m: Option<f32>,
    /// Geodesic from the final position to the nearest goal view point (metres).
    pub final_distance_m: Option<f32>,
    /// Path length: sum of the straight hops taken (metres).
    pub path_m: f32,
    /// Steps taken.
    pub steps: u32,
    /// Step budget.
    pub budget: u32,
    /// How it ended.
    pub end: SubtaskEnd,
    /// The chosen memory object (GOAT), if the subtask ended on one.
    pub chosen_instance: Option<u32>,
    /// Whether the chosen object is one of the goal instances.
    pub chosen_correct: Option<bool>,
    /// Confidence stated on the final choice.
    pub final_confidence: Option<f32>,
    /// Whether the final choice was executed at the attempt limit after a rejection.
    pub forced: bool,
    /// The answer (A-EQA).
    pub answer: Option<String>,
    /// The reference answer (A-EQA).
    pub reference_answer: Option<String>,
    /// Agent floor positions, start first (metres, habitat frame `[x, y, z]`).
    pub trajectory: Vec<[f32; 3]>,
    /// Every decision of every step.
    pub decisions: Vec<DecisionRow>,
    /// VLM accounting.
    pub vlm: VlmUsage,
    /// The agent's own top-down map at the end of the subtask (PNG: occupancy, frontiers with
    /// ids, potential layer, trajectory, agent, goal view points), when `runtime.live_map` is on.
    /// Kept in the result store, not in the JSON lines.
    #[serde(skip)]
    pub agent_map_png: Option<Vec<u8>>,
}

/// One VLM exchange of an episode — its transcript: what was asked (the prompt text with image
/// placeholders, the images by hash) and what came back.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExchangeRecord {
    /// Order within the episode (by step, then by the agent's call id), from 0.
    pub seq: u32,
    /// Subtask index.
    #[serde(default)]
    pub subtask: u32,
    /// The episode's global step that made the call.
    #[serde(default)]
    pub step: u32,
    /// The call within its step (`potential f3 #1`, `prefilter`, `chain 0`).
    #[serde(default)]
    pub call: String,
    /// Call kind (`potential`, `decision-goat`...).
    pub kind: String,
    /// Latency, waits included (seconds).
    pub latency_s: f64,
    /// Prompt tokens.
    pub prompt_tokens: u64,
    /// Completion tokens.
    pub completion_tokens: u64,
    /// `ok`, or `error: <why>` for a call that failed for good.
    pub status: String,
    /// The answer text (empty for a failed call).
    pub response_text: String,
    /// The prompt as the backend received it: its text parts as sent, the `n`-th image
    /// replaced by `<image n>` ([`scope_vlm::transcript::prompt_text`]).
    #[serde(default)]
    pub prompt_text: String,
    /// SHA-256 (hex) of each image sent — the encoded file the backend received — in prompt
    /// order (`<image n>` is the `n`-th).
    pub image_hashes: Vec<String>,
    /// The request hash (hex): the cassette's key for this exchange, when the run had a
    /// cassette (`vlm.gateway.cassette`; empty otherwise).
    #[serde(default)]
    pub request_hash: String,
}

/// What the agent saw at one step, for reports and the episode view: where it stood and, by
/// content hash (SHA-256 of the stored file), its forward view and its top-down map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepView {
    /// Subtask index.
    pub subtask: u32,
    /// The episode's global step.
    pub step: u32,
    /// Agent floor position (metres, habitat frame `[x, y, z]`).
    pub position: [f32; 3],
    /// Agent heading (radians).
    pub yaw_rad: f32,
    /// The forward view (JPEG at the VLM image size), when it was stored.
    pub view: Option<String>,
    /// The top-down map after the step (PNG), when it was stored.
    pub map: Option<String>,
}

/// How an episode ended.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "status", content = "reason")]
pub enum EpisodeStatus {
    /// Every subtask ran.
    Finished,
    /// An actor failed or panicked; the reason names it.
    Failed(String),
}

impl std::fmt::Display for EpisodeStatus {
    /// `finished`, or `failed: <reason>`, for people.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Finished => f.write_str("finished"),
            Self::Failed(reason) => write!(f, "failed: {reason}"),
        }
    }
}

/// One episode's result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Queue index.
    pub index: u32,
    /// Episode id.
    pub id: String,
    /// Scene.
    pub scene: String,
    /// Benchmark.
    pub benchmark: Benchmark,
    /// Finished or failed.
    pub status: EpisodeStatus,
    /// Subtasks that completed (all of them when finished).
    pub subtasks: Vec<SubtaskRecord>,
    /// Steps over all subtasks.
    pub steps: u32,
    /// Wall time (seconds).
    pub wall_s: f64,
    /// Peak heap bytes of the episode's map and memory (voxel volume, object memory images).
    pub map_bytes: usize,
    /// Every VLM exchange, in order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub exchanges: Vec<ExchangeRecord>,
    /// What the agent saw at every step.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub views: Vec<StepView>,
    /// The images the exchanges and step views name, each once (empty when
    /// `runtime.transcript_images` is off). Kept in the result store, not in the JSON lines.
    #[serde(skip)]
    pub images: Vec<std::sync::Arc<scope_vlm::encode::EncodedImage>>,
}

impl EpisodeRecord {
    /// The hashes of every image the exchanges and step views name (each once).
    pub fn image_refs(&self) -> std::collections::BTreeSet<String> {
        let exchanged = self.exchanges.iter().flat_map(|x| x.image_hashes.iter());
        let viewed = self
            .views
            .iter()
            .flat_map(|v| v.view.iter().chain(v.map.iter()));
        exchanged.chain(viewed).cloned().collect()
    }

    /// The record of an episode that ran no step: `status` (a failure's reason, or finished
    /// for a start), no subtasks, views or exchanges.
    pub fn empty(
        index: u32,
        id: &str,
        scene: &str,
        benchmark: Benchmark,
        status: EpisodeStatus,
    ) -> Self {
        Self {
            index,
            id: id.to_owned(),
            scene: scene.to_owned(),
            benchmark,
            status,
            subtasks: Vec::new(),
            steps: 0,
            wall_s: 0.0,
            map_bytes: 0,
            exchanges: Vec::new(),
            views: Vec::new(),
            images: Vec::new(),
        }
    }

    /// VLM accounting over the subtasks.
    pub fn vlm(&self) -> VlmUsage {
        let mut u = VlmUsage::default();
        for s in &self.subtasks {
            u.merge(&s.vlm);
        }
        u
    }
}
