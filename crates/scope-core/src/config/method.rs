//! The navigation method (`[method]`): the exploration kind, frontier potentials, the
//! potential graph, the decision policy and the validator.

use super::{ConfigError, check, positive, unit};
use serde::{Deserialize, Serialize};

/// How the agent explores (METHOD.md §11).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ExplorationKind {
    /// The VLM chooses among memory snapshots and frontiers (SCOPE, 3D-Mem and the ablations).
    Vlm,
    /// The nearest frontier is explored; the VLM is asked only whether a remembered object is
    /// the goal.
    NearestFrontier,
}

/// How a frontier's potential P is aggregated from a potential answer (METHOD.md §6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PotentialAggregate {
    /// The model's own overall score (the reference; default).
    Model,
    /// The weighted mean of the three ratings (`weight_semantic`, `weight_explore`,
    /// `weight_goal`).
    WeightedMean,
}

/// What the policy is shown next to each frontier (METHOD.md §7).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyValue {
    /// The exploration value E of the frontier's node (the paper; default).
    Exploration,
    /// Only P of the frontier's node (the reference code).
    Potential,
}

/// What the decision prompt shows when the prefilter call fails for good (METHOD.md §8, §14).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PrefilterFallback {
    /// Every seen class (ours; default): a failed call hides nothing.
    All,
    /// The first `prefilter_top_k` classes in alphabetical order (the reference code).
    FirstK,
}

/// What an unclear validator verdict or a failed validate call counts as (METHOD.md §9).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum UnclearVerdict {
    /// CONFIRM (the reference; default).
    Confirm,
    /// REJECT.
    Reject,
}

/// What happens when a step's decision attempts run out right after a rejection (METHOD.md §9,
/// §14).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OnExhausted {
    /// Execute the rejected choice (the paper's statistics of choices "executed at the retry
    /// limit"; default).
    Execute,
    /// Return no choice: the subtask ends where the agent stands (the reference code).
    Stop,
}

/// The navigation method (crate `scope-agent`, METHOD.md §6–§9, §11): which components run and
/// every constant they use. The variants in `config/variants/` switch parts of it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MethodConfig {
    /// How the agent explores: `"vlm"` or `"nearest-frontier"`.
    pub exploration: ExplorationKind,
    /// Frontier potential estimation (§6).
    pub potential: PotentialConfig,
    /// The potential graph (§7).
    pub graph: GraphConfig,
    /// The decision policy (§8).
    pub policy: PolicyConfig,
    /// Self-reconsideration (§9).
    pub validator: ValidatorConfig,
}

impl Default for MethodConfig {
    fn default() -> Self {
        Self {
            exploration: ExplorationKind::Vlm,
            potential: PotentialConfig::default(),
            graph: GraphConfig::default(),
            policy: PolicyConfig::default(),
            validator: ValidatorConfig::default(),
        }
    }
}

/// Frontier potential estimation (METHOD.md §6). Ratings and scores are on the 1–5 scale.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PotentialConfig {
    /// Whether frontiers get a potential call at all (false: 3D-Mem, nearest-frontier).
    pub enabled: bool,
    /// Value of a `High` rating.
    pub rating_high: f32,
    /// Value of a `Medium` rating.
    pub rating_medium: f32,
    /// Value of a `Low` rating.
    pub rating_low: f32,
    /// Value of a missing rating, and of every field when the call fails for good.
    pub rating_missing: f32,
    /// Lowest score (scores and P are clamped to [`score_min`, `score_max`]).
    pub score_min: f32,
    /// Highest score.
    pub score_max: f32,
    /// How P is formed: `"model"` (the model's overall score) or `"weighted-mean"`.
    pub aggregate: PotentialAggregate,
    /// Weight of semantic richness in the weighted mean (normalised by the sum of weights).
    pub weight_semantic: f32,
    /// Weight of explorability in the weighted mean.
    pub weight_explore: f32,
    /// Weight of goal relevance in the weighted mean.
    pub weight_goal: f32,
    /// Cache per frontier only, never rescoring for a new goal (the reference's behaviour);
    /// false caches per (frontier, goal).
    pub reference_cache: bool,
    /// Potential calls per frontier, counting re-asks after a malformed answer (≥ 1).
    pub max_attempts: u32,
}

impl Default for PotentialConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            rating_high: 4.5,
            rating_medium: 3.0,
            rating_low: 1.5,
            rating_missing: 3.0,
            score_min: 1.0,
            score_max: 5.0,
            aggregate: PotentialAggregate::Model,
            weight_semantic: 1.0,
            weight_explore: 1.0,
            weight_goal: 1.0,
            reference_cache: false,
            max_attempts: 2,
        }
    }
}

/// The potential graph (METHOD.md §7): a 2D grid of nodes over the floor (habitat x, z).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraphConfig {
    /// Whether estimates go through the graph (false: the policy sees the raw P of the latest
    /// estimate, or nothing when potentials are off).
    pub enabled: bool,
    /// Node cell side (metres).
    pub cell_m: f32,
    /// Radius R of an estimate's influence (metres): α = max(0, 1 − d/R).
    pub radius_m: f32,
    /// Value of a node no estimate has reached yet, in [0, score_max] (0: the reference).
    pub prior_value: f32,
    /// Decay a node towards `prior_value` by `decay_factor` per update event since the one that
    /// last touched it, the current one included (the reference, whose prior is 0).
    pub decay: bool,
    /// Decay per update event (dimensionless, in (0, 1]).
    pub decay_factor: f32,
    /// Damp α after a node's first and third update (the reference).
    pub damping: bool,
    /// α factor once a node has had one update.
    pub damping_after_first: f32,
    /// α factor once a node has had three updates.
    pub damping_after_third: f32,
    /// Nodes within this distance of the agent get a visit each step (metres).
    pub visit_radius_m: f32,
    /// Weight of P in the exploration value E.
    pub weight_potential: f32,
    /// Weight of p_sem in E.
    pub weight_semantic: f32,
    /// Weight of p_explore in E.
    pub weight_explore: f32,
    /// Weight of p_goal in E.
    pub weight_goal: f32,
    /// Visit penalty γ: E is multiplied by max(`visit_floor`, 1/(1 + γ·visits)).
    pub visit_gamma: f32,
    /// Floor of the visit factor, in [0, 1].
    pub visit_floor: f32,
    /// What the policy sees next to a frontier: `"exploration"` (E) or `"potential"` (P).
    pub policy_value: PolicyValue,
}

impl Default for GraphConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            cell_m: 1.0,
            radius_m: 3.0,
            prior_value: 0.0,
            decay: true,
            decay_factor: 0.95,
            damping: true,
            damping_after_first: 0.7,
            damping_after_third: 0.5,
            visit_radius_m: 1.5,
            weight_potential: 0.5,
            weight_semantic: 0.0,
            weight_explore: 0.3,
            weight_goal: 0.2,
            visit_gamma: 0.5,
            visit_floor: 0.1,
            policy_value: PolicyValue::Exploration,
        }
    }
}

/// The decision policy (METHOD.md §8).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolicyConfig {
    /// Decision calls per step, counting re-asks and reconsiderations (5 SCOPE, 3 3D-Mem).
    pub max_attempts: u32,
    /// Run the class prefilter call each step that has seen classes (as the reference does,
    /// however few there are).
    pub prefilter: bool,
    /// Classes the prefilter keeps.
    pub prefilter_top_k: u32,
    /// What is shown when the prefilter call fails for good: `"all"` classes (default) or the
    /// `"first-k"` alphabetically (the reference code).
    pub prefilter_on_failure: PrefilterFallback,
    /// Show frontiers as images (false: a text description — visible classes, distance,
    /// direction).
    pub frontier_images: bool,
    /// In a text description, classes covering less of the frontier image than this fraction
    /// are left out (in [0, 1]).
    pub frontier_text_min_share: f32,
    /// Most classes named in a frontier's text description.
    pub frontier_text_max_classes: u32,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            max_attempts: 5,
            prefilter: true,
            prefilter_top_k: 10,
            prefilter_on_failure: PrefilterFallback::All,
            frontier_images: true,
            frontier_text_min_share: 0.01,
            frontier_text_max_classes: 6,
        }
    }
}

/// Self-reconsideration (METHOD.md §9).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ValidatorConfig {
    /// Validate snapshot-object choices.
    pub enabled: bool,
    /// A choice rejected this many times is accepted without validation when picked again.
    pub accept_after_rejections: u32,
    /// What an unclear verdict or a failed call counts as: `"confirm"` or `"reject"`.
    pub unclear_verdict: UnclearVerdict,
    /// When the attempts run out after a rejection: `"execute"` the rejected choice (the paper)
    /// or `"stop"` where the agent stands (the reference code).
    pub on_exhausted: OnExhausted,
    /// Notes for the policy after the 1st, 2nd, 3rd... rejection of one choice in a step (the
    /// last one repeats); each rejected choice appends its note to the next decision prompt.
    /// `{class}` is replaced by the rejected object's class.
    pub reject_notes: Vec<String>,
}

impl Default for ValidatorConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            accept_after_rejections: 3,
            unclear_verdict: UnclearVerdict::Confirm,
            on_exhausted: OnExhausted::Execute,
            reject_notes: vec![
                "Your previous choice ({class}) was checked and rejected: it does not seem to be the goal. Reconsider all options.".into(),
                "The {class} you chose was rejected again: that class was not suitable. Choose a different object or a frontier.".into(),
                "Your choices were rejected several times. Make your best choice.".into(),
            ],
        }
    }
}

impl MethodConfig {
    /// Checks the ranges of every `method.*` key.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the first offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let p = &self.potential;
        for (k, v) in [
            ("method.potential.rating_high", p.rating_high),
            ("method.potential.rating_medium", p.rating_medium),
            ("method.potential.rating_low", p.rating_low),
            ("method.potential.rating_missing", p.rating_missing),
        ] {
            check(
                k,
                v,
                v >= p.score_min && v <= p.score_max,
                "must lie in [score_min, score_max]",
            )?;
        }
        check(
            "method.potential.score_max",
            p.score_max,
            p.score_min.is_finite() && p.score_max.is_finite() && p.score_max > p.score_min,
            "must exceed method.potential.score_min",
        )?;
        for (k, v) in [
            ("method.potential.weight_semantic", p.weight_semantic),
            ("method.potential.weight_explore", p.weight_explore),
            ("method.potential.weight_goal", p.weight_goal),
        ] {
            check(k, v, v.is_finite() && v >= 0.0, "must be >= 0")?;
        }
        check(
            "method.potential.weight_goal",
            p.weight_goal,
            p.weight_semantic + p.weight_explore + p.weight_goal > 0.0,
            "the three rating weights must not all be 0",
        )?;
        check(
            "method.potential.max_attempts",
            p.max_attempts,
            p.max_attempts >= 1,
            "must be at least 1",
        )?;
        let g = &self.graph;
        positive("method.graph.cell_m", g.cell_m)?;
        positive("method.graph.radius_m", g.radius_m)?;
        check(
            "method.graph.visit_radius_m",
            g.visit_radius_m,
            g.visit_radius_m.is_finite() && g.visit_radius_m >= 0.0,
            "must be >= 0",
        )?;
        check(
            "method.graph.prior_value",
            g.prior_value,
            g.prior_value >= 0.0 && g.prior_value <= p.score_max,
            "must lie in [0, method.potential.score_max]",
        )?;
        check(
            "method.graph.decay_factor",
            g.decay_factor,
            g.decay_factor > 0.0 && g.decay_factor <= 1.0,
            "must be in (0, 1]",
        )?;
        unit("method.graph.damping_after_first", g.damping_after_first)?;
        unit("method.graph.damping_after_third", g.damping_after_third)?;
        for (k, v) in [
            ("method.graph.weight_potential", g.weight_potential),
            ("method.graph.weight_semantic", g.weight_semantic),
            ("method.graph.weight_explore", g.weight_explore),
            ("method.graph.weight_goal", g.weight_goal),
            ("method.graph.visit_gamma", g.visit_gamma),
        ] {
            check(k, v, v.is_finite() && v >= 0.0, "must be >= 0")?;
        }
        check(
            "method.graph.weight_goal",
            g.weight_goal,
            g.weight_potential + g.weight_semantic + g.weight_explore + g.weight_goal > 0.0,
            "the four exploration weights must not all be 0",
        )?;
        unit("method.graph.visit_floor", g.visit_floor)?;
        let q = &self.policy;
        check(
            "method.policy.max_attempts",
            q.max_attempts,
            q.max_attempts >= 1,
            "must be at least 1",
        )?;
        check(
            "method.policy.prefilter_top_k",
            q.prefilter_top_k,
            q.prefilter_top_k >= 1,
            "must be at least 1",
        )?;
        unit(
            "method.policy.frontier_text_min_share",
            q.frontier_text_min_share,
        )?;
        let v = &self.validator;
        check(
            "method.validator.reject_notes",
            v.reject_notes.len(),
            !v.reject_notes.is_empty(),
            "needs at least one note",
        )?;
        Ok(())
    }
}
