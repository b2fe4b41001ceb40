//! The grounded surrogate VLM: answers every call kind in the same text format a real model
//! would, computed from the request's [`Grounding`] (what each image shows, from the renderer's
//! instance channel) plus commonsense priors (`P(category | room)` from HM3D).
//!
//! - **Noise** ([`NoiseProfile`]): misses (instances not seen, more often when small),
//!   hallucinations (the goal seen where it is not), score noise, overconfidence, malformed answers,
//!   and style variation (markdown, preambles, case) that exercises the parsers.
//! - **Latency**: log-normal per call kind with the reference's measured means times
//!   `time_scale`, slept with `tokio::time::sleep` (so paused-time tests run instantly).
//! - **Faults**: 429 with `Retry-After`, 500, hangs (timeouts), truncated bodies, drawn per
//!   attempt.
//! - **Blind answers** ([`CallKind::BlindAnswer`]): a guess from the question's wording and the
//!   priors alone (the request carries no reference answer, and the surrogate ignores one if it
//!   is there), so an unanswered question's fallback scores what a model that cannot see scores.
//! - **Determinism**: the answer and latency are functions of `(seed, request)` only
//!   ([`VlmRequest::surrogate_key`], which names images by id so the HTTP server gives the same
//!   answers); faults are functions of `(seed, request, attempt number)`.

#[cfg(feature = "io")]
use crate::backend::{BackendError, BoxFuture, VlmBackend};
use crate::request::{
    CallKind, GoalGrounding, GoalKind, Grounding, ImageGrounding, ImageId, RequestHash, Usage,
    VlmRequest, VlmResponse,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use scope_core::config::{NoiseProfile, SurrogateConfig};
use scope_core::priors::Priors;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::sync::Mutex;
use std::time::Duration;

/// A fault the surrogate injects into one attempt.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fault {
    /// 429 with this `Retry-After`.
    RateLimited(Duration),
    /// 500.
    Server,
    /// Hang for this long (the client times out).
    Hang(Duration),
    /// A body cut short.
    Truncated,
}

const STRUCTURE: &[&str] = &[
    "wall", "floor", "ceiling", "door", "doorway", "window", "rug", "carpet",
];

/// Colours a blind guess picks from (the commonest furniture colours).
const BLIND_COLOURS: &[&str] = &["White", "Brown", "Black", "Grey"];

/// Materials a blind guess picks from.
const BLIND_MATERIALS: &[&str] = &["Wood", "Metal", "Fabric"];

/// The grounded surrogate VLM.
#[derive(Debug)]
pub struct Surrogate {
    cfg: SurrogateConfig,
    profile: NoiseProfile,
    attempts: Mutex<HashMap<RequestHash, u32>>,
}

impl Surrogate {
    /// A surrogate with the `[vlm.surrogate]` settings (the active profile is chosen there).
    pub fn new(cfg: &SurrogateConfig) -> Self {
        let profile = match cfg.profile {
            scope_core::config::NoiseProfileKind::Oracle => cfg.oracle.clone(),
            scope_core::config::NoiseProfileKind::Strong => cfg.strong.clone(),
            scope_core::config::NoiseProfileKind::Weak => cfg.weak.clone(),
        };
        Self {
            cfg: cfg.clone(),
            profile,
            attempts: Mutex::new(HashMap::new()),
        }
    }

    /// The configuration it runs with.
    pub fn config(&self) -> &SurrogateConfig {
        &self.cfg
    }

    fn rng(&self, key: &RequestHash, stream: &str, n: u32) -> ChaCha8Rng {
        let mut h = Sha256::new();
        h.update(self.cfg.seed.to_le_bytes());
        h.update(key.0);
        h.update(stream.as_bytes());
        h.update(n.to_le_bytes());
        ChaCha8Rng::from_seed(h.finalize().into())
    }

    /// The latency this request takes (deterministic; `time_scale` applied).
    pub fn latency(&self, req: &VlmRequest) -> Duration {
        let mean = match req.kind {
            CallKind::DecisionGoat | CallKind::DecisionEqa => self.cfg.latency_decision_s,
            CallKind::Potential => self.cfg.latency_potential_s,
            CallKind::Prefilter => self.cfg.latency_prefilter_s,
            CallKind::Validate => self.cfg.latency_validate_s,
            CallKind::AnswerJudge => self.cfg.latency_judge_s,
            CallKind::BlindAnswer => self.cfg.latency_blind_s,
        } as f64
            * self.cfg.time_scale as f64;
        if mean <= 0.0 {
            return Duration::ZERO;
        }
        let sigma = self.cfg.latency_sigma as f64;
        let mut rng = self.rng(&req.surrogate_key(), "latency", 0);
        let z = normal(&mut rng);
        let secs = (mean.ln() - sigma * sigma / 2.0 + sigma * z).exp();
        Duration::from_secs_f64(secs.clamp(0.0, 3600.0))
    }

    /// The fault injected into the next attempt at this request, if any (advances the
    /// request's attempt counter).
    pub fn next_fault(&self, req: &VlmRequest) -> Option<Fault> {
        let f = &self.cfg.faults;
        if f.rate_429 + f.rate_500 + f.rate_timeout + f.rate_truncated <= 0.0 {
            return None;
        }
        let key = req.surrogate_key();
        let n = {
            let mut map = self.attempts.lock().unwrap_or_else(|e| e.into_inner());
            let c = map.entry(key).or_insert(0);
            *c += 1;
            *c
        };
        let u: f32 = self.rng(&key, "fault", n).random();
        let mut acc = f.rate_429;
        if u < acc {
            return Some(Fault::RateLimited(Duration::from_secs_f32(f.retry_after_s)));
        }
        acc += f.rate_500;
        if u < acc {
            return Some(Fault::Server);
        }
        acc += f.rate_timeout;
        if u < acc {
            return Some(Fault::Hang(Duration::from_secs_f32(f.hang_s)));
        }
        acc += f.rate_truncated;
        if u < acc {
            return Some(Fault::Truncated);
        }
        None
    }

    /// One attempt: draws a fault, sleeps the latency, answers. A hang sleeps `hang_s` and then
    /// reports the fault (the client should have given up long before).
    ///
    /// # Errors
    /// The injected [`Fault`].
    #[cfg(feature = "io")]
    pub async fn respond(&self, req: &VlmRequest) -> Result<VlmResponse, Fault> {
        let fault = self.next_fault(req);
        if let Some(Fault::Hang(d)) = fault {
            tokio::time::sleep(d).await;
            return Err(Fault::Hang(d));
        }
        let lat = self.latency(req);
        if !lat.is_zero() {
            tokio::time::sleep(lat).await;
        }
        if let Some(f) = fault {
            return Err(f);
        }
        Ok(self.answer(req))
    }

    /// The answer to a request, without latency or faults (deterministic).
    pub fn answer(&self, req: &VlmRequest) -> VlmResponse {
        let key = req.surrogate_key();
        let mut rng = self.rng(&key, "answer", 0);
        let text = Answerer {
            p: &self.profile,
            g: &req.grounding,
            priors: Priors::embedded(),
        }
        .answer(req.kind, &mut rng);
        VlmResponse {
            usage: Usage {
                prompt_tokens: req.estimated_prompt_tokens(),
                completion_tokens: (text.len() / 4 + 1) as u32,
            },
            text,
            model: self.cfg.model.clone(),
            finish_reason: Some("stop".into()),
        }
    }
}

#[cfg(feature = "io")]
impl VlmBackend for Surrogate {
    fn model(&self) -> &str {
        &self.cfg.model
    }

    fn call<'a>(&'a self, req: &'a VlmRequest) -> BoxFuture<'a, Result<VlmResponse, BackendError>> {
        Box::pin(async move {
            let url = "surrogate://in-process".to_owned();
            self.respond(req).await.map_err(|f| match f {
                Fault::RateLimited(d) => BackendError::RateLimited {
                    retry_after: Some(d),
                    url,
                },
                Fault::Server => BackendError::Server {
                    status: 500,
                    snippet: "injected server error".into(),
                    url,
                },
                Fault::Hang(after) => BackendError::Timeout { after, url },
                Fault::Truncated => BackendError::Malformed {
                    message: "injected truncated body".into(),
                    url,
                },
            })
        })
    }
}

/// A standard normal draw (Box–Muller).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-12);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn norm_cat(s: &str) -> String {
    s.trim().to_ascii_lowercase().replace([' ', '-'], "_")
}

/// Whether two category names mean the same category (directly or through the priors' tags).
fn same_category(priors: &Priors, a: &str, b: &str) -> bool {
    let (na, nb) = (norm_cat(a), norm_cat(b));
    if na == nb {
        return true;
    }
    match (
        priors.resolve(&a.replace('_', " ")),
        priors.resolve(&b.replace('_', " ")),
    ) {
        (Some(x), Some(y)) => x.category == y.category,
        _ => false,
    }
}

struct Answerer<'a> {
    p: &'a NoiseProfile,
    g: &'a Grounding,
    priors: &'a Priors,
}

struct Seen {
    categories: Vec<(String, f32)>,
    floor_share: f32,
    door: bool,
    room: Option<String>,
}

impl Answerer<'_> {
    fn answer(&self, kind: CallKind, rng: &mut ChaCha8Rng) -> String {
        if rng.random::<f32>() < self.p.malformed_rate {
            return self.malformed(kind, rng);
        }
        let lines = match kind {
            CallKind::Potential => self.potential(rng),
            CallKind::Prefilter => self.prefilter(rng),
            CallKind::DecisionGoat => self.decision_goat(rng),
            CallKind::DecisionEqa => self.decision_eqa(rng),
            CallKind::Validate => self.validate(rng),
            CallKind::AnswerJudge => self.judge(rng),
            CallKind::BlindAnswer => self.blind(rng),
        };
        self.style(lines, rng)
    }

    /// What the model "sees" in an image: visible instances minus misses.
    fn seen(&self, img: Option<&ImageGrounding>, rng: &mut ChaCha8Rng) -> Seen {
        let mut s = Seen {
            categories: Vec::new(),
            floor_share: 0.0,
            door: false,
            room: None,
        };
        let Some(img) = img else {
            return s;
        };
        s.room = img.room_type.clone();
        for v in &img.visible {
            let c = norm_cat(&v.category);
            if c == "floor" {
                s.floor_share += v.pixel_share;
                continue;
            }
            if c == "door" || c == "doorway" {
                s.door = true;
                continue;
            }
            if STRUCTURE.contains(&c.as_str()) {
                continue;
            }
            // Small things are missed more: miss probability rises as the share falls below 1%.
            let small = (0.01 / v.pixel_share.max(1e-5)).clamp(1.0, 3.0);
            if rng.random::<f32>() < (self.p.miss_rate * small).min(1.0) {
                continue;
            }
            s.categories.push((c, v.pixel_share));
        }
        s
    }

    fn room_weights(&self, seen: &Seen) -> Vec<(String, f64)> {
        let keys: Vec<String> = self.priors.room_region_counts.keys().cloned().collect();
        let total: f64 = self
            .priors
            .room_region_counts
            .values()
            .map(|v| *v as f64)
            .sum::<f64>()
            .max(1.0);
        let mut w: Vec<(String, f64)> = keys
            .iter()
            .map(|k| {
                let prior =
                    self.priors.room_region_counts.get(k).copied().unwrap_or(0) as f64 / total;
                let mut l = prior.max(1e-3);
                for (c, _) in &seen.categories {
                    if let Some(cp) = self.priors.resolve(&c.replace('_', " ")) {
                        l *= cp.p_in(k) as f64 + 0.02;
                    }
                }
                if let Some(room) = &seen.room {
                    l *= if norm_cat(room) == *k { 10.0 } else { 0.5 };
                }
                (k.clone(), l)
            })
            .collect();
        let sum: f64 = w.iter().map(|(_, v)| v).sum::<f64>().max(1e-12);
        for (_, v) in &mut w {
            *v /= sum;
        }
        w
    }

    /// How likely the goal is to be found going towards what was seen, in [0, 1].
    fn relevance(&self, goal: &GoalGrounding, seen: &Seen) -> f32 {
        if seen
            .categories
            .iter()
            .any(|(c, _)| same_category(self.priors, c, &goal.category))
        {
            return 1.0;
        }
        let Some(gp) = self.priors.resolve(&goal.category.replace('_', " ")) else {
            return 0.3;
        };
        let max = gp
            .p_present
            .values()
            .copied()
            .fold(0.0f32, f32::max)
            .max(1e-3);
        let p: f64 = self
            .room_weights(seen)
            .iter()
            .map(|(k, w)| w * gp.p_in(k) as f64)
            .sum();
        // Little seen, little evidence: damp towards "Low".
        let evidence = 0.4 + 0.6 * (seen.categories.len() as f32 / 2.0).min(1.0);
        ((p as f32) / max * evidence).clamp(0.0, 0.95)
    }

    fn goal(&self) -> GoalGrounding {
        self.g.goal.clone().unwrap_or(GoalGrounding {
            kind: GoalKind::Object,
            category: "object".into(),
            instance: None,
        })
    }

    fn image(&self, id: Option<ImageId>) -> Option<&ImageGrounding> {
        id.and_then(|i| self.g.image(i))
    }

    fn potential(&self, rng: &mut ChaCha8Rng) -> Vec<String> {
        let goal = self.goal();
        let img = self.image(self.g.frontiers.first().and_then(|f| f.image));
        let seen = self.seen(img, rng);
        let mut rel = self.relevance(&goal, &seen);
        if rng.random::<f32>() < self.p.hallucination_rate {
            rel = 1.0;
        }
        let n = seen.categories.len();
        let sem = if n >= 4 {
            1.0
        } else if n >= 2 {
            0.5
        } else {
            0.0
        };
        let exp = if img.is_none() {
            0.5
        } else if seen.door || seen.floor_share > 0.25 {
            1.0
        } else if seen.floor_share > 0.08 {
            0.5
        } else {
            0.0
        };
        let rate = |v: f32| {
            if v >= 0.75 {
                "High"
            } else if v >= 0.3 {
                "Medium"
            } else {
                "Low"
            }
        };
        let raw = 1.0 + 4.0 * (0.6 * rel + 0.25 * exp + 0.15 * sem);
        let score = (raw + self.p.score_noise * normal(rng) as f32).clamp(1.0, 5.0);
        let cats: Vec<&str> = seen
            .categories
            .iter()
            .take(3)
            .map(|(c, _)| c.as_str())
            .collect();
        let what = if cats.is_empty() {
            "little of note".to_owned()
        } else {
            cats.join(", ").replace('_', " ")
        };
        vec![
            format!("Semantic richness: {}", rate(sem)),
            format!("Explorability: {}", rate(exp)),
            format!("Goal relevance: {}", rate(rel)),
            format!("Score: {score:.1}"),
            format!(
                "Reason: The view shows {what}{}, which {} a {} nearby.",
                if seen.door { " and a doorway" } else { "" },
                if rel >= 0.75 {
                    "strongly suggests"
                } else if rel >= 0.3 {
                    "may suggest"
                } else {
                    "does not suggest"
                },
                goal.category.replace('_', " ")
            ),
        ]
    }

    fn cooccurrence(&self, class: &str, goal: &str) -> f64 {
        if same_category(self.priors, class, goal) {
            return 10.0;
        }
        let (Some(c), Some(g)) = (
            self.priors.resolve(&class.replace('_', " ")),
            self.priors.resolve(&goal.replace('_', " ")),
        ) else {
            return 0.0;
        };
        let total: f64 = self
            .priors
            .room_region_counts
            .values()
            .map(|v| *v as f64)
            .sum::<f64>()
            .max(1.0);
        self.priors
            .room_region_counts
            .iter()
            .map(|(k, n)| (*n as f64 / total) * c.p_in(k) as f64 * g.p_in(k) as f64)
            .sum()
    }

    fn prefilter(&self, rng: &mut ChaCha8Rng) -> Vec<String> {
        let goal = self.goal();
        let mut scored: Vec<(f64, &String)> = self
            .g
            .classes
            .iter()
            .map(|c| {
                let noise = self.p.score_noise as f64 * 0.05 * normal(rng);
                (self.cooccurrence(c, &goal.category) + noise, c)
            })
            .collect();
        scored.sort_by(|a, b| b.0.total_cmp(&a.0));
        let k = (self.g.top_k.max(1) as usize).min(scored.len());
        scored
            .iter()
            .take(k)
            .enumerate()
            .map(|(i, (_, c))| format!("{}. {}", i + 1, c))
            .collect()
    }

    fn object_matches(
        &self,
        goal: &GoalGrounding,
        category: &str,
        instance: Option<scope_core::InstanceId>,
    ) -> bool {
        match (goal.kind, goal.instance) {
            (GoalKind::Object, _) | (_, None) => {
                same_category(self.priors, category, &goal.category)
            }
            (_, Some(want)) => instance == Some(want),
        }
    }

    /// The frontier with the best (noisy) value: shown score plus what its image suggests.
    fn best_frontier(
        &self,
        rng: &mut ChaCha8Rng,
        goal: Option<&GoalGrounding>,
    ) -> Option<(usize, f32, f32)> {
        let mut vals: Vec<(usize, f32)> = self
            .g
            .frontiers
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let mut v = f.score.unwrap_or(3.0);
                if let Some(goal) = goal {
                    let seen = self.seen(self.image(f.image), rng);
                    v += 1.5 * self.relevance(goal, &seen);
                }
                v += self.p.score_noise * normal(rng) as f32;
                (i, v)
            })
            .collect();
        vals.sort_by(|a, b| b.1.total_cmp(&a.1));
        let best = vals.first()?;
        let margin = vals.get(1).map_or(2.0, |s| best.1 - s.1);
        Some((best.0, best.1, margin))
    }

    fn confidence(&self, base: f32) -> f32 {
        (base + self.p.overconfidence).clamp(1.0, 99.0)
    }

    fn decision_goat(&self, rng: &mut ChaCha8Rng) -> Vec<String> {
        let goal = self.goal();
        // A remembered object that is the goal, if the model notices it.
        let mut hit = None;
        'outer: for (i, s) in self.g.snapshots.iter().enumerate() {
            for (j, o) in s.objects.iter().enumerate() {
                if self.object_matches(&goal, &o.category, o.instance)
                    && rng.random::<f32>() >= self.p.miss_rate
                {
                    hit = Some((i, j, o.category.clone()));
                    break 'outer;
                }
            }
        }
        if hit.is_none() && rng.random::<f32>() < self.p.hallucination_rate {
            // Claims a related object is the goal.
            let mut best: Option<(f64, usize, usize, String)> = None;
            for (i, s) in self.g.snapshots.iter().enumerate() {
                for (j, o) in s.objects.iter().enumerate() {
                    let c = self.cooccurrence(&o.category, &goal.category);
                    if best.as_ref().is_none_or(|b| c > b.0) {
                        best = Some((c, i, j, o.category.clone()));
                    }
                }
            }
            if let Some((_, i, j, cat)) = best {
                return vec![
                    format!("Snapshot {i}, Object {j}"),
                    format!("Confidence: {:.0}", self.confidence(70.0)),
                    format!(
                        "Reason: The {} in Snapshot {i} looks like the goal.",
                        cat.replace('_', " ")
                    ),
                ];
            }
        }
        if let Some((i, j, cat)) = hit {
            return vec![
                format!("Snapshot {i}, Object {j}"),
                format!("Confidence: {:.0}", self.confidence(90.0)),
                format!(
                    "Reason: Snapshot {i} shows a {}, which matches the goal.",
                    cat.replace('_', " ")
                ),
            ];
        }
        match self.best_frontier(rng, Some(&goal)) {
            Some((f, _, margin)) => vec![
                format!("Frontier {f}"),
                format!(
                    "Confidence: {:.0}",
                    self.confidence(35.0 + 15.0 * margin.clamp(0.0, 3.0))
                ),
                format!(
                    "Reason: Frontier {f} is the most promising direction to find a {}.",
                    goal.category.replace('_', " ")
                ),
            ],
            None => {
                // Nothing to explore and nothing found: commit to the first object there is.
                let first = self
                    .g
                    .snapshots
                    .iter()
                    .enumerate()
                    .find(|(_, s)| !s.objects.is_empty());
                match first {
                    Some((i, _)) => vec![
                        format!("Snapshot {i}, Object 0"),
                        format!("Confidence: {:.0}", self.confidence(10.0)),
                        "Reason: No frontier is left, so this is my best guess.".into(),
                    ],
                    None => vec![
                        "Frontier 0".into(),
                        "Confidence: 1".into(),
                        "Reason: There is nothing to choose from.".into(),
                    ],
                }
            }
        }
    }

    fn decision_eqa(&self, rng: &mut ChaCha8Rng) -> Vec<String> {
        let q = self
            .g
            .question
            .clone()
            .unwrap_or(crate::request::QuestionGrounding {
                question: String::new(),
                answer: None,
                instances: Vec::new(),
            });
        let relevant = self.g.snapshots.iter().position(|s| {
            let in_image = self
                .g
                .image(s.image)
                .is_some_and(|im| im.visible.iter().any(|v| q.instances.contains(&v.id)));
            let in_objects = s
                .objects
                .iter()
                .any(|o| o.instance.is_some_and(|i| q.instances.contains(&i)));
            (in_image || in_objects) && rng.random::<f32>() >= self.p.miss_rate
        });
        let answer = q.answer.clone().unwrap_or_else(|| "I am not sure".into());
        if let Some(i) = relevant {
            let wrong = rng.random::<f32>() < self.p.hallucination_rate;
            let ans = if wrong {
                "I think it is the one next to the wall".to_owned()
            } else {
                answer
            };
            return vec![
                format!("Snapshot {i}"),
                format!("Answer: {ans}"),
                format!(
                    "Confidence: {:.0}",
                    self.confidence(if wrong { 60.0 } else { 88.0 })
                ),
            ];
        }
        if let Some((f, _, margin)) = self.best_frontier(rng, None) {
            return vec![
                format!("Frontier {f}"),
                format!(
                    "Confidence: {:.0}",
                    self.confidence(35.0 + 15.0 * margin.clamp(0.0, 3.0))
                ),
                "Reason: The answer is not visible yet; this direction is the most promising."
                    .into(),
            ];
        }
        if !self.g.snapshots.is_empty() {
            return vec![
                "Snapshot 0".into(),
                "Answer: I am not sure".into(),
                format!("Confidence: {:.0}", self.confidence(5.0)),
            ];
        }
        vec![
            "Frontier 0".into(),
            "Reason: There is nothing to choose from.".into(),
        ]
    }

    fn validate(&self, rng: &mut ChaCha8Rng) -> Vec<String> {
        if let Some(q) = &self.g.question {
            return self.validate_eqa(q, rng);
        }
        let goal = self.goal();
        let Some(ch) = &self.g.chosen else {
            return vec![
                "REJECT".into(),
                "Reason: I cannot tell which object was chosen.".into(),
            ];
        };
        let visible = self.g.image(ch.snapshot_image).is_none_or(|im| {
            im.visible.is_empty()
                || ch
                    .instance
                    .is_none_or(|i| im.visible.iter().any(|v| v.id == i))
        });
        let right = visible && self.object_matches(&goal, &ch.category, ch.instance);
        let confirm = if right {
            rng.random::<f32>() >= self.p.miss_rate * 0.5
        } else {
            rng.random::<f32>() < self.p.hallucination_rate
        };
        let cat = ch.category.replace('_', " ");
        if confirm {
            vec![
                "CONFIRM".into(),
                format!("Reason: The {cat} in the picture matches the goal."),
            ]
        } else {
            vec![
                "REJECT".into(),
                format!("Reason: The {cat} in the picture does not match the goal."),
            ]
        }
    }

    /// A-EQA validation: the snapshot supports the proposed answer when it shows one of the
    /// instances that answer the question and the answer agrees with the reference (token F1 ≥
    /// 0.5; without a reference, sight of the instances is enough).
    fn validate_eqa(
        &self,
        q: &crate::request::QuestionGrounding,
        rng: &mut ChaCha8Rng,
    ) -> Vec<String> {
        let shows = self.g.chosen.as_ref().is_some_and(|ch| {
            self.g
                .image(ch.snapshot_image)
                .is_some_and(|im| im.visible.iter().any(|v| q.instances.contains(&v.id)))
        });
        let proposed = self.g.candidate.clone().unwrap_or_default();
        let agrees = q
            .answer
            .as_ref()
            .is_none_or(|r| token_f1(&proposed, r) >= 0.5);
        let right = shows && agrees;
        let confirm = if right {
            rng.random::<f32>() >= self.p.miss_rate * 0.5
        } else {
            rng.random::<f32>() < self.p.hallucination_rate
        };
        if confirm {
            vec![
                "CONFIRM".into(),
                "Reason: The picture shows what the answer says.".into(),
            ]
        } else if !shows {
            vec![
                "REJECT".into(),
                "Reason: The picture does not show what the question asks about.".into(),
            ]
        } else {
            vec![
                "REJECT".into(),
                "Reason: What the picture shows does not support that answer.".into(),
            ]
        }
    }

    fn judge(&self, rng: &mut ChaCha8Rng) -> Vec<String> {
        let cand = self.g.candidate.clone().unwrap_or_default();
        let f1 = self
            .g
            .references
            .iter()
            .map(|r| token_f1(&cand, r))
            .fold(0.0f32, f32::max);
        let mut mark = (1.0 + 4.0 * f1).round() as i32;
        if rng.random::<f32>() < self.p.score_noise * 0.2 {
            mark += if rng.random::<bool>() { 1 } else { -1 };
        }
        let mark = mark.clamp(1, 5);
        vec![
            format!("Mark: {mark}"),
            format!(
                "Reason: The answer {} the reference.",
                match mark {
                    5 => "means the same as",
                    3 | 4 => "partly matches",
                    _ => "does not match",
                }
            ),
        ]
    }

    /// A blind answer: a guess from the question's wording and the priors only. The grounding's
    /// reference answer and answer instances are never read, so the guess is right only when
    /// commonsense is (a bed is in the bedroom), never because the surrogate knows the house.
    fn blind(&self, rng: &mut ChaCha8Rng) -> Vec<String> {
        let question = self.g.question.as_ref().map_or("", |q| q.question.as_str());
        let w: Vec<String> = question
            .split(|c: char| !c.is_alphanumeric())
            .filter(|x| !x.is_empty())
            .map(str::to_lowercase)
            .collect();
        let has = |x: &str| w.iter().any(|y| y == x);
        let first = w.first().map_or("", String::as_str);
        let category = self.mentioned_category(&w);
        let room = self.mentioned_room(&w);
        let unknown = || "I cannot tell without seeing the house".to_owned();
        let guess = if first == "where" {
            category
                .and_then(|c| self.likeliest_room(c))
                .map_or_else(unknown, |r| format!("In the {}", r.replace('_', " ")))
        } else if first == "how" && w.get(1).is_some_and(|x| x == "many") {
            let u: f32 = rng.random();
            if u < 0.6 {
                "One"
            } else if u < 0.9 {
                "Two"
            } else {
                "Three"
            }
            .to_owned()
        } else if matches!(first, "is" | "are" | "does" | "do" | "can" | "was") {
            if rng.random::<bool>() { "Yes" } else { "No" }.to_owned()
        } else if has("colour") || has("color") {
            BLIND_COLOURS[rng.random_range(0..BLIND_COLOURS.len())].to_owned()
        } else if has("made") {
            BLIND_MATERIALS[rng.random_range(0..BLIND_MATERIALS.len())].to_owned()
        } else if has("standing") {
            let on = category.and_then(|c| {
                c.placement.iter().find_map(|p| match p {
                    scope_core::priors::Placement::On(list) => list.first().cloned(),
                    _ => None,
                })
            });
            format!(
                "On the {}",
                on.unwrap_or_else(|| "floor".into()).replace('_', " ")
            )
        } else if first == "what"
            && category.is_none()
            && let Some(room) = room
        {
            self.commonest_in(room)
                .map_or_else(unknown, |c| format!("The {}", c.replace('_', " ")))
        } else {
            unknown()
        };
        vec![format!("Answer: {guess}")]
    }

    /// The first category the question names (two-word names first, plurals accepted).
    fn mentioned_category(&self, w: &[String]) -> Option<&scope_core::priors::CategoryPrior> {
        let resolve = |name: &str| {
            self.priors
                .resolve(name)
                .or_else(|| name.strip_suffix('s').and_then(|n| self.priors.resolve(n)))
        };
        (0..w.len()).find_map(|i| {
            w.get(i + 1)
                .and_then(|next| resolve(&format!("{} {next}", w[i])))
                .or_else(|| resolve(&w[i]))
        })
    }

    /// The room type the question names, if any (`living room` → `living_room`).
    fn mentioned_room(&self, w: &[String]) -> Option<&str> {
        let rooms = &self.priors.room_region_counts;
        (0..w.len()).find_map(|i| {
            let two = w.get(i + 1).map(|next| format!("{}_{next}", w[i]));
            two.and_then(|k| rooms.get_key_value(&k))
                .or_else(|| rooms.get_key_value(&w[i]))
                .map(|(k, _)| k.as_str())
        })
    }

    /// The room type where a category is most often present.
    fn likeliest_room<'p>(&self, c: &'p scope_core::priors::CategoryPrior) -> Option<&'p str> {
        c.p_present
            .iter()
            .filter(|(_, p)| **p > 0.0)
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(k, _)| k.as_str())
    }

    /// The category most often present in a room type.
    fn commonest_in(&self, room: &str) -> Option<&str> {
        self.priors
            .categories
            .iter()
            .filter(|c| c.p_in(room) > 0.0 && !STRUCTURE.contains(&c.category.as_str()))
            .max_by(|a, b| a.p_in(room).total_cmp(&b.p_in(room)))
            .map(|c| c.category.as_str())
    }

    fn malformed(&self, kind: CallKind, rng: &mut ChaCha8Rng) -> String {
        let alt = rng.random::<bool>();
        match kind {
            CallKind::Potential => {
                "Semantic richness: Medium\nExplorability: High\nThe goal could be there.".into()
            }
            CallKind::Prefilter => "All of these objects could matter for the search.".into(),
            CallKind::DecisionGoat => {
                if alt {
                    format!(
                        "Snapshot {}, Object 0\nReason: it looks right.",
                        self.g.snapshots.len() + 2
                    )
                } else {
                    "I would keep exploring the house to find it.".into()
                }
            }
            CallKind::DecisionEqa => {
                if alt && !self.g.snapshots.is_empty() {
                    "Snapshot 0".into()
                } else {
                    "More exploration is needed.".into()
                }
            }
            CallKind::Validate => "It is hard to say from this picture.".into(),
            CallKind::AnswerJudge => "Mark: 9".into(),
            CallKind::BlindAnswer => "Answer:".into(),
        }
    }

    /// Markdown, a preamble or upper case, sometimes, as real models do.
    fn style(&self, lines: Vec<String>, rng: &mut ChaCha8Rng) -> String {
        if rng.random::<f32>() >= self.p.style_variation {
            return lines.join("\n");
        }
        let mut lines = lines;
        match rng.random_range(0..4u32) {
            0 => {
                for l in &mut lines {
                    if let Some((a, b)) = l.split_once(": ") {
                        *l = format!("**{a}:** {b}");
                    } else {
                        *l = format!("**{l}**");
                    }
                }
            }
            1 => lines.insert(0, "Sure! Here is my answer based on the images.\n".into()),
            2 => {
                if let Some(first) = lines.first_mut() {
                    *first = first.to_uppercase();
                }
            }
            _ => {
                if let Some(first) = lines.first_mut() {
                    first.push('.');
                }
            }
        }
        lines.join("\n")
    }
}

fn words(s: &str) -> Vec<String> {
    s.split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(|w| w.to_lowercase())
        .filter(|w| !matches!(w.as_str(), "the" | "a" | "an" | "is" | "it" | "of"))
        .collect()
}

/// Token F1 between two answers (articles ignored), in [0, 1].
fn token_f1(a: &str, b: &str) -> f32 {
    let (wa, wb) = (words(a), words(b));
    if wa.is_empty() || wb.is_empty() {
        return if wa == wb { 1.0 } else { 0.0 };
    }
    let common = wa.iter().filter(|w| wb.contains(w)).count() as f32;
    if common == 0.0 {
        return 0.0;
    }
    let p = common / wa.len() as f32;
    let r = common / wb.len() as f32;
    2.0 * p * r / (p + r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parse::*;
    use crate::prompt::*;
    use crate::request::{Image, Sampling, VisibleInstance};
    use scope_core::InstanceId;
    use scope_core::config::NoiseProfileKind;
    use std::sync::Arc;

    fn cfg(profile: NoiseProfileKind) -> SurrogateConfig {
        SurrogateConfig {
            profile,
            time_scale: 1.0,
            ..SurrogateConfig::default()
        }
    }

    fn img(id: u64, visible: &[(u32, &str, f32)], room: Option<&str>) -> Arc<Image> {
        Arc::new(
            Image::reference(ImageId(id)).with_grounding(
                visible
                    .iter()
                    .map(|(i, c, s)| VisibleInstance {
                        id: InstanceId(*i),
                        category: (*c).into(),
                        pixel_share: *s,
                    })
                    .collect(),
                room.map(str::to_owned),
            ),
        )
    }

    fn set() -> PromptSet {
        PromptSet::embedded().unwrap()
    }

    fn goat(goal: Goal) -> DecisionGoatPrompt {
        DecisionGoatPrompt {
            goal,
            forward: None,
            snapshots: vec![SnapshotView {
                image: img(1, &[(3, "sofa", 0.2), (4, "bed", 0.1)], Some("bedroom")),
                objects: vec![
                    SnapshotObject {
                        category: "sofa".into(),
                        crop: None,
                        instance: Some(InstanceId(3)),
                    },
                    SnapshotObject {
                        category: "bed".into(),
                        crop: None,
                        instance: Some(InstanceId(4)),
                    },
                ],
            }],
            frontiers: vec![
                FrontierView {
                    image: Some(img(2, &[(9, "wall", 0.8)], None)),
                    description: None,
                    score: Some(1.5),
                },
                FrontierView {
                    image: Some(img(5, &[(10, "floor", 0.4), (11, "toilet", 0.05)], None)),
                    description: None,
                    score: Some(4.0),
                },
            ],
            note: None,
        }
    }

    #[test]
    fn oracle_answers_parse_and_follow_the_grounding() {
        let s = Surrogate::new(&cfg(NoiseProfileKind::Oracle));
        let set = set();
        // Goal remembered: choose it.
        let r = set
            .request(&goat(Goal::object("bed")), Sampling::default())
            .unwrap();
        let d = parse_decision_goat(&s.answer(&r).text, &[2], 2).unwrap();
        assert_eq!(
            d.choice,
            GoatChoice::Object {
                snapshot: 0,
                object: 1
            }
        );
        // Goal not remembered: the frontier that suggests it (a bathroom for a towel).
        let r = set
            .request(&goat(Goal::object("towel")), Sampling::default())
            .unwrap();
        let d = parse_decision_goat(&s.answer(&r).text, &[2], 2).unwrap();
        assert_eq!(d.choice, GoatChoice::Frontier(1));
        assert!(d.confidence.is_some());

        // Potential: a view of a toilet is relevant for a towel, a wall is not.
        let pot = |f: Arc<Image>| {
            let r = set
                .request(
                    &PotentialPrompt {
                        goal: Goal::object("towel"),
                        frontier: f,
                    },
                    Sampling::default(),
                )
                .unwrap();
            parse_potential(&s.answer(&r).text).unwrap()
        };
        let good = pot(img(
            7,
            &[(1, "toilet", 0.1), (2, "sink", 0.05), (3, "floor", 0.3)],
            None,
        ));
        let bad = pot(img(8, &[(1, "wall", 0.9)], None));
        assert!(good.score > bad.score + 1.0, "{good:?} {bad:?}");
        assert_eq!(bad.goal, Some(Rating::Low));

        // Validate: right object confirmed, wrong rejected.
        let val = |cat: &str, inst: u32| {
            let r = set
                .request(
                    &ValidatePrompt {
                        goal: Goal::object("bed"),
                        snapshot: img(1, &[(3, "sofa", 0.2), (4, "bed", 0.1)], None),
                        category: cat.into(),
                        instance: Some(InstanceId(inst)),
                        eqa: None,
                    },
                    Sampling::default(),
                )
                .unwrap();
            parse_validate(&s.answer(&r).text).unwrap().verdict
        };
        assert_eq!(val("bed", 4), Verdict::Confirm);
        assert_eq!(val("sofa", 3), Verdict::Reject);

        // A-EQA validate: confirmed when the snapshot shows the answer's instance and the
        // answer agrees with the reference; rejected when either fails.
        let val_eqa = |visible: &[(u32, &str, f32)], answer: &str| {
            let r = set
                .request(
                    &ValidatePrompt {
                        goal: Goal::object("view"),
                        snapshot: img(1, visible, None),
                        category: "view".into(),
                        instance: None,
                        eqa: Some(crate::prompt::EqaClaim {
                            question: "What colour is the sofa?".into(),
                            answer: answer.into(),
                            reference: Some("blue".into()),
                            answer_instances: vec![InstanceId(3)],
                        }),
                    },
                    Sampling::default(),
                )
                .unwrap();
            parse_validate(&s.answer(&r).text).unwrap().verdict
        };
        assert_eq!(val_eqa(&[(3, "sofa", 0.2)], "Blue"), Verdict::Confirm);
        assert_eq!(val_eqa(&[(3, "sofa", 0.2)], "red"), Verdict::Reject);
        assert_eq!(val_eqa(&[(4, "bed", 0.2)], "blue"), Verdict::Reject);

        // Prefilter: the goal class first, then its room mates.
        let classes: Vec<String> = ["tv", "toilet", "towel", "bed"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let r = set
            .request(
                &PrefilterPrompt {
                    goal: Goal::object("towel"),
                    classes: classes.clone(),
                    top_k: 2,
                },
                Sampling::default(),
            )
            .unwrap();
        let kept = parse_prefilter(&s.answer(&r).text, &classes, 2).unwrap();
        assert_eq!(kept, vec!["towel".to_string(), "toilet".to_string()]);

        // Judge.
        let mark = |cand: &str| {
            let r = set
                .request(
                    &JudgePrompt {
                        question: "q".into(),
                        reference: "the sofa is blue".into(),
                        extra_answers: vec![],
                        candidate: cand.into(),
                    },
                    Sampling::judge(&scope_core::config::VlmConfig::default()),
                )
                .unwrap();
            parse_judge(&s.answer(&r).text).unwrap()
        };
        assert_eq!(mark("The sofa is blue"), 5);
        assert_eq!(mark("a red chair"), 1);

        // EQA: snapshot with the answer instance.
        let r = set
            .request(
                &DecisionEqaPrompt {
                    question: "What colour is the sofa?".into(),
                    answer: Some("blue".into()),
                    answer_instances: vec![InstanceId(3)],
                    forward: None,
                    snapshots: goat(Goal::object("bed")).snapshots,
                    frontiers: vec![],
                    note: None,
                },
                Sampling::default(),
            )
            .unwrap();
        let d = parse_decision_eqa(&s.answer(&r).text, 1, 0).unwrap();
        assert_eq!(
            d.choice,
            EqaChoice::Snapshot {
                snapshot: 0,
                answer: "blue".into()
            }
        );
    }

    #[test]
    fn answers_and_latencies_are_deterministic_per_seed_and_request() {
        let set = set();
        let r = set
            .request(&goat(Goal::object("towel")), Sampling::default())
            .unwrap();
        let a = Surrogate::new(&cfg(NoiseProfileKind::Weak));
        let b = Surrogate::new(&cfg(NoiseProfileKind::Weak));
        assert_eq!(a.answer(&r), b.answer(&r));
        assert_eq!(a.latency(&r), b.latency(&r));
        let mut other = cfg(NoiseProfileKind::Weak);
        other.seed = 99;
        let c = Surrogate::new(&other);
        // Different seeds give different latencies (continuous draws).
        assert_ne!(a.latency(&r), c.latency(&r));
    }

    #[test]
    fn latency_means_follow_the_measured_means_times_the_scale() {
        let s = Surrogate::new(&cfg(NoiseProfileKind::Strong));
        let set = set();
        let mut sum = 0.0;
        let n = 400;
        for i in 0..n {
            let p = JudgePrompt {
                question: format!("q{i}"),
                reference: "r".into(),
                extra_answers: vec![],
                candidate: "c".into(),
            };
            let mut r = set.request(&p, Sampling::default()).unwrap();
            r.kind = CallKind::DecisionGoat;
            sum += s.latency(&r).as_secs_f64();
        }
        let mean = sum / n as f64;
        assert!((mean - 11.5).abs() < 1.0, "mean decision latency {mean}");
        let mut zero = cfg(NoiseProfileKind::Strong);
        zero.time_scale = 0.0;
        let r = set
            .request(&goat(Goal::object("bed")), Sampling::default())
            .unwrap();
        assert_eq!(Surrogate::new(&zero).latency(&r), Duration::ZERO);
    }

    #[test]
    fn noise_profiles_order_accuracy_and_malformed_rates() {
        let set = set();
        let run = |p: NoiseProfileKind| {
            let s = Surrogate::new(&cfg(p));
            let (mut right, mut bad) = (0, 0);
            for i in 0..300u64 {
                let mut g = goat(Goal::object("bed"));
                g.snapshots[0].image = img(1000 + i, &[(3, "sofa", 0.2), (4, "bed", 0.1)], None);
                let r = set.request(&g, Sampling::default()).unwrap();
                match parse_decision_goat(&s.answer(&r).text, &[2], 2) {
                    Ok(d)
                        if d.choice
                            == (GoatChoice::Object {
                                snapshot: 0,
                                object: 1,
                            }) =>
                    {
                        right += 1
                    }
                    Ok(_) => {}
                    Err(_) => bad += 1,
                }
            }
            (right, bad)
        };
        let (o, ob) = run(NoiseProfileKind::Oracle);
        let (s, _) = run(NoiseProfileKind::Strong);
        let (w, wb) = run(NoiseProfileKind::Weak);
        assert_eq!((o, ob), (300, 0));
        assert!(o > s && s > w, "oracle {o} strong {s} weak {w}");
        assert!(wb > 5, "weak malformed {wb}");
    }

    #[test]
    fn faults_follow_their_rates_and_vary_per_attempt() {
        let mut c = cfg(NoiseProfileKind::Oracle);
        c.faults.rate_429 = 0.25;
        c.faults.rate_500 = 0.25;
        let s = Surrogate::new(&c);
        let set = set();
        let r = set
            .request(&goat(Goal::object("bed")), Sampling::default())
            .unwrap();
        let faults: Vec<Option<Fault>> = (0..400).map(|_| s.next_fault(&r)).collect();
        let none = faults.iter().filter(|f| f.is_none()).count();
        let rl = faults
            .iter()
            .filter(|f| matches!(f, Some(Fault::RateLimited(_))))
            .count();
        assert!((150..250).contains(&none), "{none}");
        assert!((60..140).contains(&rl), "{rl}");
    }

    #[test]
    fn blind_answers_are_deterministic_guesses_that_never_see_the_reference() {
        let set = set();
        let blind = |s: &Surrogate, q: &str| {
            let r = set
                .request(
                    &BlindAnswerPrompt { question: q.into() },
                    Sampling::default(),
                )
                .unwrap();
            parse_blind_answer(&s.answer(&r).text).unwrap()
        };
        let q = "What colour is the sofa in the living room?";
        // Grounded, the surrogate knows the sofa is turquoise; blind, it cannot.
        let oracle = Surrogate::new(&cfg(NoiseProfileKind::Oracle));
        let grounded = set
            .request(
                &DecisionEqaPrompt {
                    question: q.into(),
                    answer: Some("Turquoise".into()),
                    answer_instances: vec![InstanceId(3)],
                    forward: None,
                    snapshots: goat(Goal::object("sofa")).snapshots,
                    frontiers: vec![],
                    note: None,
                },
                Sampling::default(),
            )
            .unwrap();
        assert!(oracle.answer(&grounded).text.contains("Turquoise"));
        for seed in 0..20 {
            for profile in [NoiseProfileKind::Strong, NoiseProfileKind::Weak] {
                let mut c = cfg(profile);
                c.seed = seed;
                let (a, b) = (Surrogate::new(&c), Surrogate::new(&c));
                let r = set
                    .request(
                        &BlindAnswerPrompt { question: q.into() },
                        Sampling::default(),
                    )
                    .unwrap();
                assert_eq!(a.answer(&r), b.answer(&r), "seed {seed}");
                assert!(
                    !a.answer(&r).text.to_lowercase().contains("turquoise"),
                    "seed {seed}: {}",
                    a.answer(&r).text
                );
            }
        }
        // Even a blind request that (wrongly) carries the reference and the answer's view in its
        // grounding is answered from the question alone.
        let mut leaky = set
            .request(
                &BlindAnswerPrompt { question: q.into() },
                Sampling::default(),
            )
            .unwrap();
        let answer_view = img(1, &[(3, "sofa", 0.3)], Some("living_room"));
        leaky.grounding.images = vec![answer_view.grounding()];
        if let Some(g) = leaky.grounding.question.as_mut() {
            g.answer = Some("Turquoise".into());
            g.instances = vec![InstanceId(3)];
        }
        leaky.grounding.references = vec!["Turquoise".into()];
        assert!(!oracle.answer(&leaky).text.contains("Turquoise"));
        // Commonsense still answers what commonsense can.
        assert_eq!(blind(&oracle, "Where is the bed?"), "In the bedroom");
        assert_eq!(
            blind(&oracle, "What is the lamp in the bedroom standing on?"),
            "On the nightstand"
        );
        assert!(
            ["Yes", "No"]
                .contains(&blind(&oracle, "Is the tv in the living room switched on?").as_str())
        );
        assert!(
            ["One", "Two", "Three"]
                .contains(&blind(&oracle, "How many chairs are there in the kitchen?").as_str())
        );
        assert_eq!(
            blind(
                &oracle,
                "What is the red wooden object next to the sofa in the living room?"
            ),
            "I cannot tell without seeing the house"
        );
        // Blind calls have their own latency mean.
        let mut slow = cfg(NoiseProfileKind::Oracle);
        slow.latency_blind_s = 0.0;
        let r = set
            .request(
                &BlindAnswerPrompt { question: q.into() },
                Sampling::default(),
            )
            .unwrap();
        assert_eq!(Surrogate::new(&slow).latency(&r), Duration::ZERO);
        assert!(oracle.latency(&r) > Duration::ZERO);
    }

    #[test]
    fn token_f1_bounds() {
        assert_eq!(token_f1("the sofa is blue", "Sofa blue"), 1.0);
        assert_eq!(token_f1("", "x"), 0.0);
        assert!(token_f1("blue sofa chair", "blue sofa") < 1.0);
    }

    #[tokio::test(start_paused = true)]
    async fn respond_sleeps_the_latency_in_virtual_time() {
        let s = Surrogate::new(&cfg(NoiseProfileKind::Oracle));
        let r = set()
            .request(&goat(Goal::object("bed")), Sampling::default())
            .unwrap();
        let want = s.latency(&r);
        let t0 = tokio::time::Instant::now();
        let ans = s.call(&r).await.unwrap();
        assert!(t0.elapsed() >= want);
        assert_eq!(ans.model, "scope-surrogate");
        assert!(ans.usage.prompt_tokens > 0);
    }
}
