//! Image encoding for the wire: resize to the configured square size, encode as JPEG (quality
//! from config, q85 default) or PNG (fast level — the default PNG level costs ~30 ms a frame),
//! hash the encoded file (SHA-256: how transcripts and the store name an image), and cache the
//! result by image id so an image shown in many prompts (a memory snapshot across steps) is
//! encoded once. The base64 data URL is built when a request body is (the HTTP client's), never
//! kept: the cache holds each file once, and the in-process surrogate never pays for base64.

use crate::request::{Image, ImageId};
use base64::Engine as _;
use image::ImageEncoder as _;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use scope_core::config::{VlmConfig, VlmImageFormat};
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// Errors encoding an image.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// The image has no pixels (a reference-only image).
    #[error("image {0} has no pixels to encode")]
    NoPixels(ImageId),
    /// The codec failed.
    #[error("image {id}: encoding failed: {message}")]
    Codec {
        /// The image.
        id: ImageId,
        /// The codec's message.
        message: String,
    },
}

/// One encoded image file: what a backend receives for an image part.
pub struct EncodedImage {
    /// MIME type (`image/jpeg`, `image/png`).
    pub mime: &'static str,
    /// The encoded file.
    pub data: Arc<[u8]>,
    sha256: [u8; 32],
}

impl std::fmt::Debug for EncodedImage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EncodedImage")
            .field("mime", &self.mime)
            .field("len", &self.data.len())
            .field("sha256", &self.hash())
            .finish()
    }
}

/// Two encodings are equal when they are the same file.
impl PartialEq for EncodedImage {
    fn eq(&self, other: &Self) -> bool {
        self.mime == other.mime && self.sha256 == other.sha256
    }
}

impl EncodedImage {
    /// An encoded file of type `mime` (`image/png` for a map the driver drew), hashed.
    pub fn from_file(mime: &'static str, data: Vec<u8>) -> Self {
        let sha256 = Sha256::digest(&data).into();
        Self {
            mime,
            data: data.into(),
            sha256,
        }
    }

    /// SHA-256 of the encoded file, as 64 lower-case hex digits: the image's name in
    /// transcripts and in the store (and what a server that hashes the bytes it received
    /// finds).
    pub fn hash(&self) -> String {
        crate::request::hex(&self.sha256)
    }

    /// Encoded size (bytes, before base64).
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// Whether the file is empty (never, for an encoder's output).
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// `data:<mime>;base64,<...>` (built on each call: ~10 µs for a 20 kB JPEG).
    pub fn data_url(&self) -> String {
        let b64 = base64::engine::general_purpose::STANDARD.encode(&self.data);
        format!("data:{};base64,{b64}", self.mime)
    }
}

/// Encodes images and caches the encodings by image id.
#[derive(Debug)]
pub struct ImageEncoder {
    format: VlmImageFormat,
    size: u32,
    quality: u8,
    capacity: usize,
    cache: Mutex<HashMap<ImageId, Arc<EncodedImage>>>,
}

impl ImageEncoder {
    /// An encoder with the `[vlm]` image settings.
    pub fn new(cfg: &VlmConfig) -> Self {
        Self::with(
            cfg.image_format,
            cfg.image_size,
            cfg.jpeg_quality,
            cfg.image_cache_entries as usize,
        )
    }

    /// An encoder with explicit settings (`size` in pixels, square).
    pub fn with(format: VlmImageFormat, size: u32, quality: u8, capacity: usize) -> Self {
        Self {
            format,
            size: size.max(1),
            quality: quality.clamp(1, 100),
            capacity: capacity.max(1),
            cache: Mutex::new(HashMap::new()),
        }
    }

    /// The encoding of `image`, from the cache when it was encoded before.
    ///
    /// # Errors
    /// [`EncodeError`] for an image without pixels or a codec failure.
    pub fn encode(&self, image: &Image) -> Result<Arc<EncodedImage>, EncodeError> {
        if let Some(hit) = self.lock().get(&image.id) {
            return Ok(hit.clone());
        }
        let enc = Arc::new(scope_core::phase::phase("encode", || {
            self.encode_uncached(image)
        })?);
        let mut cache = self.lock();
        if cache.len() >= self.capacity {
            // Simple bound: drop everything; ids of a finished episode are never asked again.
            cache.clear();
        }
        cache.insert(image.id, enc.clone());
        Ok(enc)
    }

    /// The encoding of `image` if it is cached (no encoding work).
    pub fn cached_encoding(&self, image: &Image) -> Option<Arc<EncodedImage>> {
        self.lock().get(&image.id).cloned()
    }

    /// Number of cached encodings.
    pub fn cached(&self) -> usize {
        self.lock().len()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<ImageId, Arc<EncodedImage>>> {
        // A poisoned cache is still a valid cache (entries are inserted whole).
        self.cache.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn encode_uncached(&self, image: &Image) -> Result<EncodedImage, EncodeError> {
        if !image.has_pixels() {
            return Err(EncodeError::NoPixels(image.id));
        }
        let codec = |e: image::ImageError| EncodeError::Codec {
            id: image.id,
            message: e.to_string(),
        };
        if image.rgb.len() != (image.width as usize) * (image.height as usize) * 3 {
            return Err(EncodeError::Codec {
                id: image.id,
                message: "pixel buffer does not match the size".into(),
            });
        }
        let resized;
        let (w, h, raw): (u32, u32, &[u8]) = if image.width == self.size
            && image.height == self.size
        {
            (image.width, image.height, &image.rgb[..])
        } else {
            resized = crate::resize::resize_rgb(&image.rgb, image.width, image.height, self.size);
            (self.size, self.size, &resized[..])
        };
        let (mime, out) = match self.format {
            VlmImageFormat::Jpeg => ("image/jpeg", jpeg(image.id, raw, w, h, self.quality)?),
            VlmImageFormat::Png => {
                let mut out = Vec::with_capacity(256 * 1024);
                PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive)
                    .write_image(raw, w, h, image::ExtendedColorType::Rgb8)
                    .map_err(codec)?;
                ("image/png", out)
            }
        };
        Ok(EncodedImage::from_file(mime, out))
    }
}

/// `image` as a JPEG at its own size and `quality` (1–100): for pictures shown rather than sent
/// (the dashboard's episode view).
///
/// # Errors
/// [`EncodeError`] for an image without pixels, a buffer that does not match its size, or a
/// side over 65 535 pixels.
pub fn jpeg_at_own_size(image: &Image, quality: u8) -> Result<Vec<u8>, EncodeError> {
    if !image.has_pixels() {
        return Err(EncodeError::NoPixels(image.id));
    }
    let expected = (image.width as usize) * (image.height as usize) * 3;
    if image.rgb.len() != expected {
        return Err(EncodeError::Codec {
            id: image.id,
            message: "pixel buffer does not match the size".into(),
        });
    }
    jpeg(
        image.id,
        &image.rgb,
        image.width,
        image.height,
        quality.clamp(1, 100),
    )
}

/// RGB8 pixels `raw` (`w · h · 3` bytes) as a JPEG.
fn jpeg(id: ImageId, raw: &[u8], w: u32, h: u32, quality: u8) -> Result<Vec<u8>, EncodeError> {
    let side = |v: u32| {
        u16::try_from(v).map_err(|_| EncodeError::Codec {
            id,
            message: format!("{w}x{h} is too large for JPEG (at most 65535 a side)"),
        })
    };
    let mut out = Vec::with_capacity(64 * 1024);
    jpeg_encoder::Encoder::new(&mut out, quality)
        .encode(raw, side(w)?, side(h)?, jpeg_encoder::ColorType::Rgb)
        .map_err(|e| EncodeError::Codec {
            id,
            message: e.to_string(),
        })?;
    Ok(out)
}

/// Decodes a `data:<mime>;base64,<...>` URL into its bytes (the server side of the wire).
pub fn decode_data_url(url: &str) -> Option<(String, Vec<u8>)> {
    let rest = url.strip_prefix("data:")?;
    let (meta, data) = rest.split_once(',')?;
    let mime = meta.strip_suffix(";base64")?;
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(data)
        .ok()?;
    Some((mime.to_owned(), bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u64, side: u32) -> Image {
        let rgb: Vec<u8> = (0..side * side * 3).map(|i| (i % 251) as u8).collect();
        Image::from_rgb(ImageId(id), side, side, rgb).unwrap()
    }

    #[test]
    fn jpeg_and_png_decode_back_at_the_configured_size() {
        for fmt in [VlmImageFormat::Jpeg, VlmImageFormat::Png] {
            let enc = ImageEncoder::with(fmt, 36, 85, 8);
            let e = enc.encode(&frame(1, 100)).unwrap();
            let (mime, bytes) = decode_data_url(&e.data_url()).unwrap();
            assert_eq!(mime, e.mime);
            assert_eq!(&bytes[..], &e.data[..]);
            assert_eq!(e.hash(), crate::request::hex(&Sha256::digest(&bytes)));
            let back = image::load_from_memory(&bytes).unwrap();
            assert_eq!((back.width(), back.height()), (36, 36));
        }
    }

    #[test]
    fn cache_is_keyed_by_id_and_bounded() {
        let enc = ImageEncoder::with(VlmImageFormat::Jpeg, 16, 85, 2);
        let a = enc.encode(&frame(1, 32)).unwrap();
        let a2 = enc.encode(&frame(1, 32)).unwrap();
        assert!(Arc::ptr_eq(&a, &a2));
        enc.encode(&frame(2, 32)).unwrap();
        assert_eq!(enc.cached(), 2);
        enc.encode(&frame(3, 32)).unwrap();
        assert!(enc.cached() <= 2);
        assert!(matches!(
            enc.encode(&Image::reference(ImageId(9))),
            Err(EncodeError::NoPixels(_))
        ));
        assert!(decode_data_url("data:image/png,xx").is_none());
    }
}
