//! # scope-vlm
//!
//! The VLM boundary of SCOPE-rs: every VLM call of every episode goes through this crate.
//!
//! - [`request`]: a call is a [`CallKind`], ordered text/image [`Part`]s, [`Sampling`] and a
//!   [`Grounding`] (what the renderer knows each image shows; only surrogates read it).
//! - [`prompt`]: typed prompts rendered from `prompts/<kind>.j2` (minijinja, strict undefined)
//!   with interleaved image parts; templates are checked at start-up.
//! - [`parse`]: tolerant parsers for every answer kind, with corrective notes for re-asks.
//! - [`encode`]: JPEG/PNG encoding to data URLs, cached by image id.
//! - [`backend`]: the [`VlmBackend`] trait and its typed [`BackendError`]s.
//! - [`surrogate`]: the grounded surrogate VLM (noise profiles, latencies, fault injection).
//! - [`openai`]: the client for any OpenAI-compatible chat-completions server.
//! - [`transcript`]: what the VLM saw — prompt text with image placeholders and the encoded
//!   images, as the client sent them and as a server received them.
//! - [`wire`]: the chat-completions wire types shared by the client and the server.
//! - [`server`]: the surrogate as an OpenAI-compatible HTTP server (`scope vlm-sim serve`).
//! - [`gateway`]: the process-wide gateway (concurrency, RPM/TPM buckets, retries, breaker,
//!   deadlines, accounting, cassette).
//!
//! The crate depends on `scope-core` only; the agent layer fills prompts from the simulator.
#![warn(missing_docs)]

pub mod backend;
pub mod encode;
#[cfg(feature = "io")]
pub mod gateway;
#[cfg(feature = "io")]
pub mod openai;
pub mod parse;
pub mod prompt;
pub mod request;
mod resize;
#[cfg(feature = "io")]
pub mod server;
pub mod surrogate;
pub mod transcript;
pub mod wire;

pub use backend::{BackendError, VlmBackend};
#[cfg(feature = "io")]
pub use gateway::{Gateway, GatewayAnswer, VlmError};
pub use prompt::PromptSet;
pub use request::{CallKind, Grounding, Image, ImageId, Part, Sampling, VlmRequest, VlmResponse};
