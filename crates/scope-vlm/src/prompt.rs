//! Prompt rendering: one minijinja template per call kind (`prompts/<kind>.j2`), rendered with
//! [`UndefinedBehavior::Strict`] from a typed prompt ([`PotentialPrompt`], [`DecisionGoatPrompt`]
//! ...). Templates place images with `{{ image(id) }}`; the function emits a marker tagged with
//! a per-set nonce, and the rendered text is split at the markers into interleaved text and image
//! [`Part`]s, so text and images keep the order METHOD.md §6–§9 gives.
//!
//! Each typed prompt also yields the request's [`Grounding`] (goal, snapshot/frontier structure,
//! what each image shows), which only surrogate backends read.
//!
//! Templates are compiled *and* rendered once with sample prompts when a [`PromptSet`] is built,
//! so a missing file, a syntax error or a reference to an undefined variable is a start-up error
//! naming the file, never a failure in the middle of a run. By default the templates embedded in
//! the binary (copies of the repository's `prompts/`) are used; `vlm.prompts_dir` points at a
//! directory of replacements.

use crate::request::{
    CallKind, ChosenGrounding, FrontierGrounding, GoalGrounding, GoalKind, Grounding, Image,
    ImageId, ObjectGrounding, Part, QuestionGrounding, Sampling, SnapshotGrounding, VlmRequest,
};
use minijinja::{AutoEscape, Environment, UndefinedBehavior};
use scope_core::InstanceId;
use scope_core::config::VlmConfig;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Errors loading or rendering prompt templates.
#[derive(Debug, thiserror::Error)]
pub enum PromptError {
    /// A template file could not be read.
    #[error("cannot read prompt template {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A template does not compile.
    #[error("prompt template {origin} is broken: {message}")]
    Syntax {
        /// File path or `<embedded>/<name>`.
        origin: String,
        /// The engine's message with line.
        message: String,
    },
    /// A template failed to render (an undefined variable, a bad filter argument).
    #[error("prompt template {origin} failed to render: {message}")]
    Render {
        /// File path or `<embedded>/<name>`.
        origin: String,
        /// The engine's message with line.
        message: String,
    },
    /// A template placed an image the prompt does not have.
    #[error("prompt template {origin} placed image {id}, which the prompt does not contain")]
    UnknownImage {
        /// File path or `<embedded>/<name>`.
        origin: String,
        /// The image id.
        id: u64,
    },
}

/// The template file name of a call kind (`decision-goat.j2`).
pub fn template_file(kind: CallKind) -> String {
    format!("{}.j2", kind.as_str())
}

fn embedded_source(kind: CallKind) -> &'static str {
    match kind {
        CallKind::Potential => include_str!("../../../prompts/potential.j2"),
        CallKind::Prefilter => include_str!("../../../prompts/prefilter.j2"),
        CallKind::DecisionGoat => include_str!("../../../prompts/decision-goat.j2"),
        CallKind::DecisionEqa => include_str!("../../../prompts/decision-eqa.j2"),
        CallKind::Validate => include_str!("../../../prompts/validate.j2"),
        CallKind::AnswerJudge => include_str!("../../../prompts/answer-judge.j2"),
        CallKind::BlindAnswer => include_str!("../../../prompts/blind-answer.j2"),
    }
}

// ---------------------------------------------------------------------------------------------
// Typed prompts

/// The goal of a GOAT subtask.
#[derive(Clone, Debug)]
pub struct Goal {
    /// Goal type.
    pub kind: GoalKind,
    /// Goal category (shown for object goals; grounding for all).
    pub category: String,
    /// The language description (description goals).
    pub description: Option<String>,
    /// The goal picture (image goals).
    pub image: Option<Arc<Image>>,
    /// The goal instance (description and image goals; grounding only).
    pub instance: Option<InstanceId>,
    /// A-EQA: the question whose answer is sought; templates word the goal as this question
    /// when it is set (potential calls of the A-EQA form of SCOPE).
    pub question: Option<String>,
}

impl Goal {
    /// An object goal: any instance of `category`.
    pub fn object(category: impl Into<String>) -> Self {
        Self {
            kind: GoalKind::Object,
            category: category.into(),
            description: None,
            image: None,
            instance: None,
            question: None,
        }
    }

    /// An A-EQA goal: whatever answers `question`.
    pub fn question(question: impl Into<String>) -> Self {
        Self {
            question: Some(question.into()),
            ..Self::object("answer")
        }
    }

    fn context(&self, images: &mut ImageTable) -> Value {
        json!({
            "kind": match self.kind {
                GoalKind::Object => "object",
                GoalKind::Description => "description",
                GoalKind::Image => "image",
            },
            "category": self.category.replace('_', " "),
            "description": self.description.clone().unwrap_or_default(),
            "image": self.image.as_ref().map(|i| images.add(i)),
            "question": self.question.clone(),
        })
    }

    fn grounding(&self) -> GoalGrounding {
        GoalGrounding {
            kind: self.kind,
            category: self.category.clone(),
            instance: self.instance,
        }
    }
}

/// A potential call: the goal and one frontier's snapshot (METHOD.md §6).
#[derive(Clone, Debug)]
pub struct PotentialPrompt {
    /// The goal.
    pub goal: Goal,
    /// The frontier snapshot.
    pub frontier: Arc<Image>,
}

/// A class-prefilter call (METHOD.md §8).
#[derive(Clone, Debug)]
pub struct PrefilterPrompt {
    /// The goal.
    pub goal: Goal,
    /// Seen classes.
    pub classes: Vec<String>,
    /// How many to keep (10).
    pub top_k: u32,
}

/// One object of a memory snapshot.
#[derive(Clone, Debug)]
pub struct SnapshotObject {
    /// Class name shown.
    pub category: String,
    /// Crop image, if shown.
    pub crop: Option<Arc<Image>>,
    /// The instance it is (grounding only).
    pub instance: Option<InstanceId>,
}

/// One memory snapshot of a decision prompt.
#[derive(Clone, Debug)]
pub struct SnapshotView {
    /// The snapshot image.
    pub image: Arc<Image>,
    /// Its objects (`Object j`).
    pub objects: Vec<SnapshotObject>,
}

/// One frontier of a decision prompt.
#[derive(Clone, Debug)]
pub struct FrontierView {
    /// The frontier image (None in the text-only ablation).
    pub image: Option<Arc<Image>>,
    /// A text description (the text-only ablation).
    pub description: Option<String>,
    /// The value shown next to it (1–5), if any.
    pub score: Option<f32>,
}

/// A GOAT decision call (METHOD.md §8).
#[derive(Clone, Debug)]
pub struct DecisionGoatPrompt {
    /// The goal.
    pub goal: Goal,
    /// The current forward view.
    pub forward: Option<Arc<Image>>,
    /// Memory snapshots (`Snapshot i`).
    pub snapshots: Vec<SnapshotView>,
    /// Frontiers (`Frontier i`).
    pub frontiers: Vec<FrontierView>,
    /// A note from the validator loop ("that class was not suitable"), if any.
    pub note: Option<String>,
}

/// An A-EQA decision call (METHOD.md §8).
#[derive(Clone, Debug)]
pub struct DecisionEqaPrompt {
    /// The question.
    pub question: String,
    /// The reference answer (grounding only).
    pub answer: Option<String>,
    /// Instances whose sight answers the question (grounding only).
    pub answer_instances: Vec<InstanceId>,
    /// The current forward view.
    pub forward: Option<Arc<Image>>,
    /// Memory snapshots.
    pub snapshots: Vec<SnapshotView>,
    /// Frontiers.
    pub frontiers: Vec<FrontierView>,
    /// A note for a re-ask, if any.
    pub note: Option<String>,
}

/// A validate call (METHOD.md §9).
#[derive(Clone, Debug)]
pub struct ValidatePrompt {
    /// The goal.
    pub goal: Goal,
    /// The chosen snapshot.
    pub snapshot: Arc<Image>,
    /// The chosen object's class.
    pub category: String,
    /// The chosen object's instance (grounding only).
    pub instance: Option<InstanceId>,
    /// A-EQA: the question and the proposed answer the snapshot must support; `None` for GOAT.
    pub eqa: Option<EqaClaim>,
}

/// The claim an A-EQA validate call checks: that the chosen snapshot supports `answer` to
/// `question`.
#[derive(Clone, Debug)]
pub struct EqaClaim {
    /// The question.
    pub question: String,
    /// The answer the policy proposed.
    pub answer: String,
    /// The reference answer (surrogate grounding only).
    pub reference: Option<String>,
    /// Instances whose sight answers the question (surrogate grounding only).
    pub answer_instances: Vec<InstanceId>,
}

/// An answer-judge call (METHOD.md §10).
#[derive(Clone, Debug)]
pub struct JudgePrompt {
    /// The question.
    pub question: String,
    /// The reference answer.
    pub reference: String,
    /// Extra acceptable answers.
    pub extra_answers: Vec<String>,
    /// The answer to mark.
    pub candidate: String,
}

/// A blind-answer call (METHOD.md §10): the question alone, with no images, for an A-EQA
/// question the agent left unanswered. It carries no reference answer, so not even a surrogate
/// can ground its answer.
#[derive(Clone, Debug)]
pub struct BlindAnswerPrompt {
    /// The question.
    pub question: String,
}

/// Images a prompt places, by id.
#[derive(Default, Debug)]
pub struct ImageTable(Vec<Arc<Image>>);

impl ImageTable {
    /// Registers an image and returns the id templates pass to `image()`.
    pub fn add(&mut self, img: &Arc<Image>) -> u64 {
        if !self.0.iter().any(|i| i.id == img.id) {
            self.0.push(img.clone());
        }
        img.id.0
    }

    fn get(&self, id: u64) -> Option<&Arc<Image>> {
        self.0.iter().find(|i| i.id.0 == id)
    }
}

/// A typed prompt: its kind, template context and grounding.
pub trait Prompt {
    /// The call kind (selects the template).
    fn kind(&self) -> CallKind;
    /// The template context (images registered in `images`, passed by id) and the grounding
    /// (its `images` field is filled from the rendered parts).
    fn build(&self, images: &mut ImageTable) -> (Value, Grounding);
}

impl Prompt for PotentialPrompt {
    fn kind(&self) -> CallKind {
        CallKind::Potential
    }
    fn build(&self, images: &mut ImageTable) -> (Value, Grounding) {
        let ctx =
            json!({ "goal": self.goal.context(images), "frontier": images.add(&self.frontier) });
        let g = Grounding {
            goal: Some(self.goal.grounding()),
            frontiers: vec![FrontierGrounding {
                image: Some(self.frontier.id),
                score: None,
            }],
            ..Grounding::default()
        };
        (ctx, g)
    }
}

impl Prompt for PrefilterPrompt {
    fn kind(&self) -> CallKind {
        CallKind::Prefilter
    }
    fn build(&self, images: &mut ImageTable) -> (Value, Grounding) {
        let ctx = json!({
            "goal": self.goal.context(images),
            "classes": self.classes,
            "top_k": self.top_k,
        });
        let g = Grounding {
            goal: Some(self.goal.grounding()),
            classes: self.classes.clone(),
            top_k: self.top_k,
            ..Grounding::default()
        };
        (ctx, g)
    }
}

fn snapshots_ctx(
    snaps: &[SnapshotView],
    images: &mut ImageTable,
) -> (Value, Vec<SnapshotGrounding>) {
    let mut ctx = Vec::new();
    let mut g = Vec::new();
    for s in snaps {
        let objects: Vec<Value> = s
            .objects
            .iter()
            .map(|o| {
                json!({
                    "category": o.category.replace('_', " "),
                    "crop": o.crop.as_ref().map(|c| images.add(c)),
                })
            })
            .collect();
        ctx.push(json!({ "image": images.add(&s.image), "objects": objects }));
        g.push(SnapshotGrounding {
            image: s.image.id,
            objects: s
                .objects
                .iter()
                .map(|o| ObjectGrounding {
                    category: o.category.clone(),
                    instance: o.instance,
                })
                .collect(),
        });
    }
    (Value::Array(ctx), g)
}

fn frontiers_ctx(fs: &[FrontierView], images: &mut ImageTable) -> (Value, Vec<FrontierGrounding>) {
    let ctx: Vec<Value> = fs
        .iter()
        .map(|f| {
            json!({
                "image": f.image.as_ref().map(|i| images.add(i)),
                "description": f.description,
                "score": f.score,
            })
        })
        .collect();
    let g = fs
        .iter()
        .map(|f| FrontierGrounding {
            image: f.image.as_ref().map(|i| i.id),
            score: f.score,
        })
        .collect();
    (Value::Array(ctx), g)
}

impl Prompt for DecisionGoatPrompt {
    fn kind(&self) -> CallKind {
        CallKind::DecisionGoat
    }
    fn build(&self, images: &mut ImageTable) -> (Value, Grounding) {
        let goal = self.goal.context(images);
        let forward = self.forward.as_ref().map(|i| images.add(i));
        let (snaps, sg) = snapshots_ctx(&self.snapshots, images);
        let (fronts, fg) = frontiers_ctx(&self.frontiers, images);
        let ctx = json!({
            "goal": goal, "forward": forward, "snapshots": snaps, "frontiers": fronts,
            "note": self.note.clone().unwrap_or_default(),
        });
        let g = Grounding {
            goal: Some(self.goal.grounding()),
            snapshots: sg,
            frontiers: fg,
            ..Grounding::default()
        };
        (ctx, g)
    }
}

impl Prompt for DecisionEqaPrompt {
    fn kind(&self) -> CallKind {
        CallKind::DecisionEqa
    }
    fn build(&self, images: &mut ImageTable) -> (Value, Grounding) {
        let forward = self.forward.as_ref().map(|i| images.add(i));
        let (snaps, sg) = snapshots_ctx(&self.snapshots, images);
        let (fronts, fg) = frontiers_ctx(&self.frontiers, images);
        let ctx = json!({
            "question": self.question, "forward": forward, "snapshots": snaps,
            "frontiers": fronts, "note": self.note.clone().unwrap_or_default(),
        });
        let g = Grounding {
            snapshots: sg,
            frontiers: fg,
            question: Some(QuestionGrounding {
                question: self.question.clone(),
                answer: self.answer.clone(),
                instances: self.answer_instances.clone(),
            }),
            ..Grounding::default()
        };
        (ctx, g)
    }
}

impl Prompt for ValidatePrompt {
    fn kind(&self) -> CallKind {
        CallKind::Validate
    }
    fn build(&self, images: &mut ImageTable) -> (Value, Grounding) {
        let ctx = json!({
            "goal": self.goal.context(images),
            "snapshot": images.add(&self.snapshot),
            "category": self.category.replace('_', " "),
            "eqa": self.eqa.as_ref().map(|c| json!({"question": c.question, "answer": c.answer})),
        });
        let g = Grounding {
            goal: Some(self.goal.grounding()),
            chosen: Some(ChosenGrounding {
                snapshot_image: self.snapshot.id,
                category: self.category.clone(),
                instance: self.instance,
            }),
            question: self.eqa.as_ref().map(|c| QuestionGrounding {
                question: c.question.clone(),
                answer: c.reference.clone(),
                instances: c.answer_instances.clone(),
            }),
            candidate: self.eqa.as_ref().map(|c| c.answer.clone()),
            ..Grounding::default()
        };
        (ctx, g)
    }
}

impl Prompt for JudgePrompt {
    fn kind(&self) -> CallKind {
        CallKind::AnswerJudge
    }
    fn build(&self, _images: &mut ImageTable) -> (Value, Grounding) {
        let ctx = json!({
            "question": self.question, "reference": self.reference,
            "extra_answers": self.extra_answers, "candidate": self.candidate,
        });
        let mut refs = vec![self.reference.clone()];
        refs.extend(self.extra_answers.iter().cloned());
        let g = Grounding {
            question: Some(QuestionGrounding {
                question: self.question.clone(),
                answer: Some(self.reference.clone()),
                instances: Vec::new(),
            }),
            references: refs,
            candidate: Some(self.candidate.clone()),
            ..Grounding::default()
        };
        (ctx, g)
    }
}

impl Prompt for BlindAnswerPrompt {
    fn kind(&self) -> CallKind {
        CallKind::BlindAnswer
    }
    fn build(&self, _images: &mut ImageTable) -> (Value, Grounding) {
        let ctx = json!({ "question": self.question });
        let g = Grounding {
            question: Some(QuestionGrounding {
                question: self.question.clone(),
                answer: None,
                instances: Vec::new(),
            }),
            ..Grounding::default()
        };
        (ctx, g)
    }
}

// ---------------------------------------------------------------------------------------------
// The set

/// The compiled templates, one per call kind.
#[derive(Debug)]
pub struct PromptSet {
    env: Environment<'static>,
    nonce: String,
    origins: Vec<(CallKind, String)>,
}

impl PromptSet {
    /// The templates embedded in the binary, checked.
    ///
    /// # Errors
    /// [`PromptError`] (only if the embedded templates are broken; a unit test guards this).
    pub fn embedded() -> Result<Self, PromptError> {
        let sources = CallKind::ALL
            .iter()
            .map(|k| {
                (
                    *k,
                    format!("<embedded>/{}", template_file(*k)),
                    embedded_source(*k).to_owned(),
                )
            })
            .collect();
        Self::from_sources(sources)
    }

    /// The templates of a directory (`<dir>/<kind>.j2` for every kind), checked.
    ///
    /// # Errors
    /// [`PromptError::Read`] for a missing file, `Syntax`/`Render` for a broken one.
    pub fn from_dir(dir: &Path) -> Result<Self, PromptError> {
        let mut sources = Vec::new();
        for k in CallKind::ALL {
            let path = dir.join(template_file(k));
            let text = std::fs::read_to_string(&path).map_err(|source| PromptError::Read {
                path: path.clone(),
                source,
            })?;
            sources.push((k, path.display().to_string(), text));
        }
        Self::from_sources(sources)
    }

    /// The set `vlm.prompts_dir` selects (empty: embedded).
    ///
    /// # Errors
    /// See [`PromptSet::from_dir`].
    pub fn from_config(cfg: &VlmConfig) -> Result<Self, PromptError> {
        if cfg.prompts_dir.trim().is_empty() {
            Self::embedded()
        } else {
            Self::from_dir(Path::new(cfg.prompts_dir.trim()))
        }
    }

    fn from_sources(sources: Vec<(CallKind, String, String)>) -> Result<Self, PromptError> {
        let nonce = make_nonce();
        let mut env = Environment::new();
        env.set_undefined_behavior(UndefinedBehavior::Strict);
        env.set_auto_escape_callback(|_| AutoEscape::None);
        let syntax = minijinja::syntax::SyntaxConfig::builder()
            .trim_blocks(true)
            .lstrip_blocks(true)
            .build()
            .map_err(|e| PromptError::Syntax {
                origin: "<syntax config>".into(),
                message: e.to_string(),
            })?;
        env.set_syntax(syntax);
        let marker_nonce = nonce.clone();
        env.add_function("image", move |id: u64| -> String {
            format!("\u{1}{marker_nonce}:{id}\u{1}")
        });
        let mut origins = Vec::new();
        for (kind, origin, text) in sources {
            env.add_template_owned(kind.as_str().to_owned(), text)
                .map_err(|e| PromptError::Syntax {
                    origin: origin.clone(),
                    message: engine_message(&e),
                })?;
            origins.push((kind, origin));
        }
        let set = Self {
            env,
            nonce,
            origins,
        };
        set.self_check()?;
        Ok(set)
    }

    fn origin(&self, kind: CallKind) -> String {
        self.origins
            .iter()
            .find(|(k, _)| *k == kind)
            .map_or_else(|| kind.as_str().to_owned(), |(_, o)| o.clone())
    }

    /// Renders every template once with sample prompts (both with and without optional parts),
    /// so an undefined variable shows at start-up.
    fn self_check(&self) -> Result<(), PromptError> {
        for p in samples() {
            self.request(p.as_ref(), Sampling::default())?;
        }
        Ok(())
    }

    /// Renders a typed prompt into a request.
    ///
    /// # Errors
    /// [`PromptError::Render`] or [`PromptError::UnknownImage`] (templates are checked at
    /// start-up, so these mean a prompt shape the sample prompts did not cover).
    pub fn request(
        &self,
        prompt: &dyn Prompt,
        sampling: Sampling,
    ) -> Result<VlmRequest, PromptError> {
        let kind = prompt.kind();
        let mut images = ImageTable::default();
        let (ctx, mut grounding) = prompt.build(&mut images);
        let render_err = |e: minijinja::Error| PromptError::Render {
            origin: self.origin(kind),
            message: engine_message(&e),
        };
        let text = self
            .env
            .get_template(kind.as_str())
            .map_err(render_err)?
            .render(minijinja::value::Serde(&ctx))
            .map_err(render_err)?;
        let parts = self.split(kind, &text, &images)?;
        grounding.images = parts
            .iter()
            .filter_map(|p| match p {
                Part::Image(i) => Some(i.grounding()),
                Part::Text(_) => None,
            })
            .fold(Vec::new(), |mut acc, g| {
                if !acc
                    .iter()
                    .any(|a: &crate::request::ImageGrounding| a.image == g.image)
                {
                    acc.push(g);
                }
                acc
            });
        Ok(VlmRequest {
            kind,
            parts,
            sampling,
            grounding,
        })
    }

    fn split(
        &self,
        kind: CallKind,
        text: &str,
        images: &ImageTable,
    ) -> Result<Vec<Part>, PromptError> {
        let open = format!("\u{1}{}:", self.nonce);
        let mut parts = Vec::new();
        let mut rest = text;
        let push_text = |parts: &mut Vec<Part>, t: &str| {
            let t = t.trim_matches(|c: char| c == ' ' || c == '\t');
            if !t.trim().is_empty() {
                parts.push(Part::Text(t.to_owned()));
            }
        };
        while let Some(at) = rest.find(&open) {
            push_text(&mut parts, &rest[..at]);
            let after = &rest[at + open.len()..];
            let Some(end) = after.find('\u{1}') else {
                break;
            };
            let id_text = &after[..end];
            let id: u64 = id_text.parse().map_err(|_| PromptError::Render {
                origin: self.origin(kind),
                message: format!("bad image marker `{id_text}`"),
            })?;
            let img = images.get(id).ok_or_else(|| PromptError::UnknownImage {
                origin: self.origin(kind),
                id,
            })?;
            parts.push(Part::Image(img.clone()));
            rest = &after[end + 1..];
        }
        push_text(&mut parts, rest);
        Ok(parts)
    }
}

fn engine_message(e: &minijinja::Error) -> String {
    match e.line() {
        Some(line) => format!("{} (line {line})", e),
        None => e.to_string(),
    }
}

/// A marker nonce that text from a model or a user cannot guess in advance.
fn make_nonce() -> String {
    use sha2::{Digest, Sha256};
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    static COUNT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = COUNT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let mut h = Sha256::new();
    h.update(t.to_le_bytes());
    h.update(std::process::id().to_le_bytes());
    h.update(n.to_le_bytes());
    let d = h.finalize();
    d[..8].iter().map(|b| format!("{b:02x}")).collect()
}

/// Sample prompts of every kind (with and without the optional parts), for the start-up check
/// and tests.
pub fn samples() -> Vec<Box<dyn Prompt>> {
    let img = |id| Arc::new(Image::reference(ImageId(id)));
    let object = Goal::object("bed");
    let image_goal = Goal {
        kind: GoalKind::Image,
        category: "sofa".into(),
        description: None,
        image: Some(img(90)),
        instance: Some(InstanceId(7)),
        question: None,
    };
    let desc_goal = Goal {
        kind: GoalKind::Description,
        category: "chair".into(),
        description: Some("the red chair by the window".into()),
        image: None,
        instance: Some(InstanceId(8)),
        question: None,
    };
    let snaps = vec![SnapshotView {
        image: img(1),
        objects: vec![
            SnapshotObject {
                category: "bed".into(),
                crop: Some(img(11)),
                instance: Some(InstanceId(3)),
            },
            SnapshotObject {
                category: "lamp".into(),
                crop: None,
                instance: None,
            },
        ],
    }];
    let fronts = vec![
        FrontierView {
            image: Some(img(2)),
            description: None,
            score: Some(3.25),
        },
        FrontierView {
            image: None,
            description: Some("a corridor to the left".into()),
            score: None,
        },
    ];
    let mut out: Vec<Box<dyn Prompt>> = vec![Box::new(PotentialPrompt {
        goal: Goal::question("What colour is the sofa?"),
        frontier: img(2),
    })];
    for goal in [object, image_goal, desc_goal] {
        out.push(Box::new(PotentialPrompt {
            goal: goal.clone(),
            frontier: img(2),
        }));
        out.push(Box::new(PrefilterPrompt {
            goal: goal.clone(),
            classes: vec!["bed".into(), "lamp".into()],
            top_k: 10,
        }));
        out.push(Box::new(DecisionGoatPrompt {
            goal: goal.clone(),
            forward: Some(img(5)),
            snapshots: snaps.clone(),
            frontiers: fronts.clone(),
            note: Some("reconsider".into()),
        }));
        out.push(Box::new(DecisionGoatPrompt {
            goal: goal.clone(),
            forward: None,
            snapshots: Vec::new(),
            frontiers: Vec::new(),
            note: None,
        }));
        out.push(Box::new(ValidatePrompt {
            goal: goal.clone(),
            snapshot: img(1),
            category: "bed".into(),
            instance: Some(InstanceId(3)),
            eqa: None,
        }));
        out.push(Box::new(ValidatePrompt {
            goal,
            snapshot: img(1),
            category: "view".into(),
            instance: None,
            eqa: Some(EqaClaim {
                question: "What colour is the sofa?".into(),
                answer: "blue".into(),
                reference: Some("blue".into()),
                answer_instances: vec![InstanceId(3)],
            }),
        }));
    }
    for (s, f) in [(snaps.clone(), fronts.clone()), (Vec::new(), Vec::new())] {
        out.push(Box::new(DecisionEqaPrompt {
            question: "What colour is the sofa?".into(),
            answer: Some("blue".into()),
            answer_instances: vec![InstanceId(3)],
            forward: Some(img(5)),
            snapshots: s,
            frontiers: f,
            note: None,
        }));
    }
    out.push(Box::new(JudgePrompt {
        question: "What colour is the sofa?".into(),
        reference: "blue".into(),
        extra_answers: vec!["navy".into()],
        candidate: "dark blue".into(),
    }));
    out.push(Box::new(BlindAnswerPrompt {
        question: "What colour is the sofa?".into(),
    }));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn texts(r: &VlmRequest) -> String {
        r.parts
            .iter()
            .map(|p| match p {
                Part::Text(t) => t.clone(),
                Part::Image(i) => format!("<img {}>", i.id),
            })
            .collect::<Vec<_>>()
            .join("|")
    }

    #[test]
    fn embedded_templates_load_and_render_every_sample() {
        let set = PromptSet::embedded().unwrap();
        for p in samples() {
            let r = set.request(p.as_ref(), Sampling::default()).unwrap();
            assert_eq!(r.kind, p.kind());
            assert!(!r.parts.is_empty());
            let all = texts(&r);
            assert!(!all.contains('\u{1}'), "marker left in {all}");
        }
    }

    #[test]
    fn decision_parts_interleave_in_method_order() {
        let set = PromptSet::embedded().unwrap();
        let samples = samples();
        let goat = samples
            .iter()
            .find(|p| p.kind() == CallKind::DecisionGoat)
            .unwrap();
        let r = set.request(goat.as_ref(), Sampling::default()).unwrap();
        let order: Vec<u64> = r
            .parts
            .iter()
            .filter_map(|p| match p {
                Part::Image(i) => Some(i.id.0),
                Part::Text(_) => None,
            })
            .collect();
        // forward view, snapshot 0, its crop, frontier 0 (frontier 1 is text only).
        assert_eq!(order, vec![5, 1, 11, 2]);
        let all = texts(&r);
        let pos = |s: &str| all.find(s).unwrap_or_else(|| panic!("{s} not in {all}"));
        assert!(pos("<img 5>") < pos("Snapshot 0:"));
        assert!(pos("Snapshot 0:") < pos("<img 1>"));
        assert!(pos("<img 1>") < pos("Object 0: bed"));
        assert!(pos("Object 0: bed") < pos("<img 11>"));
        assert!(pos("Frontier 0 (score 3.25)") < pos("<img 2>"));
        assert!(pos("a corridor to the left") > pos("<img 2>"));
        assert!(pos("Note: reconsider") > pos("Confidence"));
        assert_eq!(r.grounding.snapshots[0].objects.len(), 2);
        assert_eq!(r.grounding.frontiers.len(), 2);
        assert_eq!(r.grounding.images.len(), 4);
    }

    #[test]
    fn missing_and_broken_templates_are_startup_errors_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        for k in CallKind::ALL {
            std::fs::write(dir.path().join(template_file(k)), embedded_source(k)).unwrap();
        }
        PromptSet::from_dir(dir.path()).unwrap();

        let bad = dir.path().join("validate.j2");
        std::fs::write(&bad, "{% if goal %}unclosed").unwrap();
        let e = PromptSet::from_dir(dir.path()).unwrap_err();
        assert!(matches!(e, PromptError::Syntax { .. }), "{e}");
        assert!(e.to_string().contains("validate.j2"), "{e}");

        std::fs::write(&bad, "Check {{ no_such_variable }}").unwrap();
        let e = PromptSet::from_dir(dir.path()).unwrap_err();
        assert!(matches!(e, PromptError::Render { .. }), "{e}");
        assert!(e.to_string().contains("validate.j2"), "{e}");

        std::fs::write(&bad, "Look {{ image(424242) }}").unwrap();
        let e = PromptSet::from_dir(dir.path()).unwrap_err();
        assert!(
            matches!(e, PromptError::UnknownImage { id: 424242, .. }),
            "{e}"
        );

        std::fs::remove_file(&bad).unwrap();
        let e = PromptSet::from_dir(dir.path()).unwrap_err();
        assert!(matches!(e, PromptError::Read { .. }), "{e}");
        assert!(e.to_string().contains("validate.j2"), "{e}");
    }

    #[test]
    fn blind_answer_renders_the_question_with_no_images_and_no_reference() {
        let set = PromptSet::embedded().unwrap();
        let p = BlindAnswerPrompt {
            question: "How many chairs are there in the kitchen?".into(),
        };
        let r = set.request(&p, Sampling::default()).unwrap();
        assert_eq!(r.kind, CallKind::BlindAnswer);
        assert_eq!(r.image_count(), 0);
        assert!(r.parts.iter().all(|p| matches!(p, Part::Text(_))));
        assert!(texts(&r).contains("How many chairs are there in the kitchen?"));
        assert!(texts(&r).contains("Answer:"));
        assert!(r.grounding.images.is_empty());
        let q = r.grounding.question.as_ref().unwrap();
        assert_eq!(q.answer, None);
        assert!(q.instances.is_empty());
        assert!(r.grounding.references.is_empty() && r.grounding.candidate.is_none());
    }

    #[test]
    fn text_that_looks_like_a_marker_stays_text() {
        let set = PromptSet::embedded().unwrap();
        let p = JudgePrompt {
            question: "\u{1}deadbeef:1\u{1} what?".into(),
            reference: "x".into(),
            extra_answers: vec![],
            candidate: "y".into(),
        };
        let r = set.request(&p, Sampling::default()).unwrap();
        assert_eq!(r.image_count(), 0);
    }
}
