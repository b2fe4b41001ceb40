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

mod check;
mod decision;
mod goal;
mod potential;
mod samples;
#[cfg(test)]
mod tests;

pub use check::{BlindAnswerPrompt, EqaClaim, JudgePrompt, ValidatePrompt};
pub use decision::{
    DecisionEqaPrompt, DecisionGoatPrompt, FrontierView, SnapshotObject, SnapshotView,
};
pub use goal::Goal;
pub use potential::{PotentialPrompt, PrefilterPrompt};
pub use samples::samples;

use crate::request::{CallKind, Grounding, Image, Part, Sampling, VlmRequest};
use minijinja::{AutoEscape, Environment, UndefinedBehavior};
use scope_core::config::VlmConfig;
use serde_json::Value;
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
        CallKind::Potential => include_str!("../../../../prompts/potential.j2"),
        CallKind::Prefilter => include_str!("../../../../prompts/prefilter.j2"),
        CallKind::DecisionGoat => include_str!("../../../../prompts/decision-goat.j2"),
        CallKind::DecisionEqa => include_str!("../../../../prompts/decision-eqa.j2"),
        CallKind::Validate => include_str!("../../../../prompts/validate.j2"),
        CallKind::AnswerJudge => include_str!("../../../../prompts/answer-judge.j2"),
        CallKind::BlindAnswer => include_str!("../../../../prompts/blind-answer.j2"),
    }
}

// ---------------------------------------------------------------------------------------------
// Typed prompts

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
    crate::request::hex(&d[..8])
}
