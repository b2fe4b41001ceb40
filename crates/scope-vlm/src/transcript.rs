//! What the VLM saw, as a transcript keeps it: the rendered prompt text with one placeholder
//! per image (`<image 1>`, `<image 2>`… in prompt order) and the images themselves, each the
//! encoded file the backend received and named by its SHA-256. The client side builds a
//! [`Transcript`] from a [`VlmRequest`] through the shared [`ImageEncoder`] (a cache hit when
//! the HTTP client encoded the images already); the server side rebuilds the same text and
//! hashes from a chat-completions body with [`WirePrompt::of`], so a test can compare what was
//! stored with what arrived.
//!
//! Only prompt parts reach a transcript: no header, URL or key is ever part of one.

use crate::encode::{EncodeError, EncodedImage, ImageEncoder, decode_data_url};
use crate::request::{Part, VlmRequest, hex};
use crate::wire::{ChatRequest, ContentPart, MessageContent};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::sync::Arc;

/// The placeholder of the `n`-th image of a prompt (`n` from 1): `<image n>`.
pub fn image_placeholder(n: usize) -> String {
    format!("<image {n}>")
}

/// One piece of a prompt in order: text as sent, or the next image.
#[derive(Clone, Copy, Debug)]
pub enum PromptPiece<'a> {
    /// Text, as sent.
    Text(&'a str),
    /// An image (it becomes the next placeholder).
    Image,
}

/// The prompt text of `pieces`: texts concatenated as sent, each image replaced by its
/// placeholder. The one rendering both sides of the wire use.
pub fn prompt_text<'a>(pieces: impl IntoIterator<Item = PromptPiece<'a>>) -> String {
    let mut out = String::new();
    let mut images = 0;
    for p in pieces {
        match p {
            PromptPiece::Text(t) => out.push_str(t),
            PromptPiece::Image => {
                images += 1;
                out.push_str(&image_placeholder(images));
            }
        }
    }
    out
}

fn pieces(req: &VlmRequest) -> impl Iterator<Item = PromptPiece<'_>> {
    req.parts.iter().map(|p| match p {
        Part::Text(t) => PromptPiece::Text(t),
        Part::Image(_) => PromptPiece::Image,
    })
}

/// The images of `req`, in prompt order.
fn images(req: &VlmRequest) -> impl Iterator<Item = &Arc<crate::request::Image>> {
    req.parts.iter().filter_map(|p| match p {
        Part::Image(img) => Some(img),
        Part::Text(_) => None,
    })
}

/// One exchange's prompt as the backend received it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Transcript {
    /// The prompt text with image placeholders ([`prompt_text`]).
    pub prompt: String,
    /// The images in prompt order (the `n`-th is `<image n>`), as encoded files.
    pub images: Vec<Arc<EncodedImage>>,
}

impl Transcript {
    /// The transcript of `req`, encoding its images through `encoder` (cached by image id).
    ///
    /// # Errors
    /// [`EncodeError`] for an image without pixels or a codec failure.
    pub fn of(req: &VlmRequest, encoder: &ImageEncoder) -> Result<Self, EncodeError> {
        let images = images(req)
            .map(|img| encoder.encode(img))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            prompt: prompt_text(pieces(req)),
            images,
        })
    }

    /// The transcript of `req` if every image's encoding is cached already (no encoding work),
    /// `None` otherwise.
    pub fn cached(req: &VlmRequest, encoder: &ImageEncoder) -> Option<Self> {
        let images = images(req)
            .map(|img| encoder.cached_encoding(img))
            .collect::<Option<Vec<_>>>()?;
        Some(Self {
            prompt: prompt_text(pieces(req)),
            images,
        })
    }

    /// The text of `req` with placeholders but no images: what is kept of a request whose
    /// images could not be encoded (the call fails the same way at an HTTP backend).
    pub fn text_only(req: &VlmRequest) -> Self {
        Self {
            prompt: prompt_text(pieces(req)),
            images: Vec::new(),
        }
    }

    /// The images' hashes ([`EncodedImage::hash`]) in prompt order.
    pub fn image_hashes(&self) -> Vec<String> {
        self.images.iter().map(|i| i.hash()).collect()
    }
}

/// A prompt as a server received it: the same text [`Transcript`] keeps, and the SHA-256 of
/// every image part's decoded bytes (`undecodable` for a URL that is not a base64 data URL).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct WirePrompt {
    /// The prompt text with image placeholders.
    pub prompt: String,
    /// Hex SHA-256 of each image's bytes, in prompt order.
    pub image_hashes: Vec<String>,
}

impl WirePrompt {
    /// The user messages of `body`, in order, rendered like a [`Transcript`].
    pub fn of(body: &ChatRequest) -> Self {
        let mut pieces = Vec::new();
        let mut image_hashes = Vec::new();
        for m in body.messages.iter().filter(|m| m.role == "user") {
            match &m.content {
                MessageContent::Text(t) => pieces.push(PromptPiece::Text(t)),
                MessageContent::Parts(ps) => {
                    for p in ps {
                        match p {
                            ContentPart::Text { text } => pieces.push(PromptPiece::Text(text)),
                            ContentPart::ImageUrl { image_url } => {
                                pieces.push(PromptPiece::Image);
                                image_hashes.push(match decode_data_url(&image_url.url) {
                                    Some((_, bytes)) => hex(&Sha256::digest(&bytes)),
                                    None => "undecodable".to_owned(),
                                });
                            }
                        }
                    }
                }
            }
        }
        Self {
            prompt: prompt_text(pieces),
            image_hashes,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::request::{CallKind, Image, ImageId};
    use crate::wire::{ChatMessage, ImageUrl};
    use proptest::prelude::*;
    use scope_core::config::VlmImageFormat;

    fn frame(id: u64) -> Arc<Image> {
        let rgb: Vec<u8> = (0..24 * 24 * 3)
            .map(|i| ((i * 7 + id as usize) % 251) as u8)
            .collect();
        Arc::new(Image::from_rgb(ImageId(id), 24, 24, rgb).unwrap())
    }

    fn request(texts: &[&str], images: &[u64]) -> VlmRequest {
        let mut req = VlmRequest::text(CallKind::Potential, texts[0]);
        for (i, id) in images.iter().enumerate() {
            req.parts.push(Part::Image(frame(*id)));
            if let Some(t) = texts.get(i + 1) {
                req.parts.push(Part::Text((*t).into()));
            }
        }
        req
    }

    #[test]
    fn placeholders_number_the_images_in_prompt_order() {
        let enc = ImageEncoder::with(VlmImageFormat::Jpeg, 16, 85, 8);
        let req = request(&["Look: ", " and ", " — which?"], &[1, 2]);
        assert!(Transcript::cached(&req, &enc).is_none());
        let t = Transcript::of(&req, &enc).unwrap();
        assert_eq!(t.prompt, "Look: <image 1> and <image 2> — which?");
        assert_eq!(t.images.len(), 2);
        assert_ne!(t.images[0].hash(), t.images[1].hash());
        assert_eq!(Transcript::cached(&req, &enc), Some(t.clone()));
        assert_eq!(Transcript::text_only(&req).prompt, t.prompt);
    }

    proptest! {
        /// What a server rebuilds from the body the client would send is what the client's
        /// transcript keeps: the same text and the same image hashes.
        #[test]
        fn the_wire_side_agrees_with_the_client_side(
            texts in proptest::collection::vec("[ -~\n]{0,12}", 1..5),
            images in proptest::collection::vec(0u64..4, 0..4),
        ) {
            let enc = ImageEncoder::with(VlmImageFormat::Jpeg, 16, 85, 8);
            let refs: Vec<&str> = texts.iter().map(String::as_str).collect();
            let req = request(&refs, &images);
            let t = Transcript::of(&req, &enc).unwrap();
            let parts = req
                .parts
                .iter()
                .map(|p| match p {
                    Part::Text(s) => ContentPart::Text { text: s.clone() },
                    Part::Image(img) => ContentPart::ImageUrl {
                        image_url: ImageUrl {
                            url: enc.encode(img).unwrap().data_url(),
                            detail: None,
                        },
                    },
                })
                .collect();
            let body = ChatRequest {
                model: "m".into(),
                messages: vec![ChatMessage { role: "user".into(), content: MessageContent::Parts(parts) }],
                temperature: None,
                top_p: None,
                max_tokens: None,
                seed: None,
                scope: None,
            };
            let w = WirePrompt::of(&body);
            prop_assert_eq!(w.image_hashes, t.image_hashes());
            prop_assert_eq!(w.prompt, t.prompt);
        }
    }
}
