//! Transcript images sent ahead of their episode's result. A worker publishes each image to
//! the images stream (`P.images.<run>.<sha256>`, one message per subject) as soon as its
//! episode first names it, while the episode goes on ([`ImagesAhead`]); when the episode ends
//! it waits for the stream to have stored them all and publishes a result without them. The
//! coordinator writes the images to the store as they come ([`ImageFeed`]), so a result's
//! commit carries only its record; an image the feed has not written yet when its result
//! comes is read from the stream by subject ([`fetch_image`]).
//!
//! Nothing is lost on any path: an image whose publication fails stays in the result's
//! payload, and the images of a delivery that never publishes a result are stored under its
//! run by hash, where the next delivery's identical images find them.

use crate::link::{Follow, Link, LinkError, Names, run_token};
use crate::wire::{WireError, known_mime};
use async_nats::jetstream::{self, Message};
use scope_runtime::driver::{Progress, ProgressEvent};
use scope_vlm::encode::EncodedImage;
use std::collections::HashSet;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// NATS header of an image message: its MIME type.
pub const MIME_HEADER: &str = "Scope-Mime";
/// NATS header of an image message: its run's id (the subject has only the run's token).
pub const RUN_HEADER: &str = "Scope-Run";

/// One delivery's images, sent ahead of its result (a progress sink of the episode).
#[derive(Debug)]
pub struct ImagesAhead {
    js: jetstream::Context,
    names: Names,
    run: String,
    max_payload: usize,
    rt: tokio::runtime::Handle,
    state: Mutex<AheadState>,
}

#[derive(Debug, Default)]
struct AheadState {
    /// Hashes handed to a publication (each once).
    offered: HashSet<String>,
    /// The publications, each ending with its image's hash when the stream stored it.
    pending: Vec<tokio::task::JoinHandle<Option<String>>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl ImagesAhead {
    /// The sink of one delivery of `run`; `None` outside a tokio runtime (the images then
    /// travel in the result).
    pub fn new(link: &Link, run: &str) -> Option<Arc<Self>> {
        let rt = tokio::runtime::Handle::try_current().ok()?;
        Some(Arc::new(Self {
            js: link.js.clone(),
            names: link.names.clone(),
            run: run.to_owned(),
            max_payload: link.client.server_info().max_payload,
            rt,
            state: Mutex::default(),
        }))
    }

    fn send(&self, image: Arc<EncodedImage>) {
        let hash = image.hash();
        // Room for the headers and NATS's own framing.
        if image.len() + 4096 > self.max_payload {
            return;
        }
        let mut st = lock(&self.state);
        if !st.offered.insert(hash.clone()) {
            return;
        }
        let js = self.js.clone();
        let subject = self.names.image_subject(&self.run, &hash);
        let run = self.run.clone();
        st.pending.push(self.rt.spawn(async move {
            let mut headers = async_nats::HeaderMap::new();
            headers.insert(MIME_HEADER, image.mime);
            headers.insert(RUN_HEADER, run.as_str());
            let payload = bytes::Bytes::from_owner(image.data.clone());
            let stored = match js.publish_with_headers(subject, headers, payload).await {
                Ok(ack) => ack.await.map(|_| ()).map_err(|e| e.to_string()),
                Err(e) => Err(e.to_string()),
            };
            match stored {
                Ok(()) => Some(hash),
                Err(e) => {
                    tracing::debug!(error = %e, image = %hash, "image not sent ahead; it goes with the result");
                    None
                }
            }
        }));
    }

    /// Waits for every publication to end and takes out of `images` those the stream stored;
    /// returns their hashes (what the result names as [`crate::wire::ResultHeader::ahead`]).
    pub async fn settle_into(&self, images: &mut Vec<Arc<EncodedImage>>) -> Vec<String> {
        let pending = std::mem::take(&mut lock(&self.state).pending);
        let mut stored = HashSet::new();
        for p in pending {
            if let Ok(Some(h)) = p.await {
                stored.insert(h);
            }
        }
        let mut ahead = Vec::new();
        images.retain(|i| {
            let h = i.hash();
            let went = stored.contains(&h);
            if went {
                ahead.push(h);
            }
            !went
        });
        ahead
    }
}

impl Progress for ImagesAhead {
    fn event(&self, event: ProgressEvent<'_>) {
        if let ProgressEvent::Image { image, .. } = event {
            self.send(image);
        }
    }
}

/// An image from the images stream, not yet acked.
#[derive(Debug)]
pub struct AheadImage {
    /// Its run (from its header).
    pub run: String,
    /// The image, or why the message is not one.
    pub image: Result<Arc<EncodedImage>, WireError>,
    msg: Message,
}

impl AheadImage {
    /// Acks it: it is in the store, or it is of no run the store has.
    pub async fn done(self) {
        if let Err(e) = self.msg.ack().await {
            tracing::debug!(error = %e, "an image's ack was not sent (it comes again)");
        }
    }

    /// Asks for it again after `delay` (the store could not take it now).
    pub async fn later(self, delay: Duration) {
        let _ = self
            .msg
            .ack_with(jetstream::AckKind::Nak(Some(delay)))
            .await;
    }
}

/// Reads an image message: its run from [`RUN_HEADER`], its type from [`MIME_HEADER`], and
/// a hash that matches its subject's last token.
fn read_image(
    subject: &str,
    headers: Option<&async_nats::HeaderMap>,
    payload: &[u8],
) -> (String, Result<Arc<EncodedImage>, WireError>) {
    let header = |name: &str| {
        headers
            .and_then(|h| h.get(name))
            .map(|v| v.as_str().to_owned())
            .unwrap_or_default()
    };
    let run = header(RUN_HEADER);
    let image = image_on(subject, &run, &header(MIME_HEADER), payload).map(Arc::new);
    (run, image)
}

/// The image of `payload` (of type `mime`), when `subject` is its subject in run `run`.
fn image_on(
    subject: &str,
    run: &str,
    mime: &str,
    payload: &[u8],
) -> Result<EncodedImage, WireError> {
    let bad = |message: String| WireError::Payload { at: 0, message };
    let mime = known_mime(mime).ok_or_else(|| bad(format!("image of unknown type `{mime}`")))?;
    let img = EncodedImage::from_file(mime, payload.to_vec());
    let mut tokens = subject.rsplit('.');
    let (hash, run_tok) = (tokens.next(), tokens.next());
    if hash != Some(img.hash().as_str()) {
        return Err(bad(format!(
            "image of SHA-256 {} on subject {subject}",
            img.hash()
        )));
    }
    if run_tok != Some(run_token(run).as_str()) {
        return Err(bad(format!("image of run `{run}` on subject {subject}")));
    }
    Ok(img)
}

/// The coordinator's feed of images sent ahead: one continuous pull.
#[derive(Debug)]
pub struct ImageFeed {
    messages: Follow,
}

/// Images the server may hand the coordinator ahead of its writes.
const IMAGES_IN_FLIGHT: usize = 256;

impl ImageFeed {
    /// Follows the images consumer.
    ///
    /// # Errors
    /// [`LinkError::JetStream`].
    pub async fn new(link: &Link) -> Result<Self, LinkError> {
        let consumer = link.images_consumer().await?;
        Ok(Self {
            messages: Follow::new(&consumer, IMAGES_IN_FLIGHT, "images").await?,
        })
    }

    /// Waits up to `wait` for an image, then takes those already here, up to `max` in all
    /// (empty when none came).
    ///
    /// # Errors
    /// [`LinkError::JetStream`] when the pull fails or the feed ended: the caller makes a new
    /// feed.
    pub async fn next_batch(
        &mut self,
        wait: Duration,
        max: usize,
    ) -> Result<Vec<AheadImage>, LinkError> {
        let mut next = match self.messages.next(wait).await? {
            Some(m) => m,
            None => return Ok(Vec::new()),
        };
        let mut out = Vec::new();
        loop {
            let (run, image) =
                read_image(next.subject.as_str(), next.headers.as_ref(), &next.payload);
            out.push(AheadImage {
                run,
                image,
                msg: next,
            });
            if out.len() >= max {
                return Ok(out);
            }
            // Only what is here already.
            match self.messages.ready() {
                Some(Ok(m)) => next = m,
                Some(Err(e)) => {
                    tracing::debug!(error = %e, "images feed: a pull failed");
                    return Ok(out);
                }
                None => return Ok(out),
            }
        }
    }
}

/// The image `hash` of `run` as the images stream holds it; `None` when it has none (never
/// sent ahead, or expired after `cluster.result_ttl_s`).
///
/// # Errors
/// [`LinkError::JetStream`] when the stream cannot be asked; [`LinkError::JetStream`] naming
/// the subject when what it holds is not that image.
pub async fn fetch_image(
    link: &Link,
    run: &str,
    hash: &str,
) -> Result<Option<Arc<EncodedImage>>, LinkError> {
    let n = &link.names;
    // A handle without the stream's info: no request of its own.
    let stream = link
        .js
        .get_stream_no_info(n.images_stream())
        .await
        .map_err(|e| LinkError::js(format!("stream {}", n.images_stream()), e))?;
    let subject = n.image_subject(run, hash);
    match stream.get_last_raw_message_by_subject(&subject).await {
        Ok(m) => {
            let (_, image) = read_image(&subject, Some(&m.headers), &m.payload);
            image
                .map(Some)
                .map_err(|e| LinkError::js(format!("image {subject}"), e))
        }
        Err(e)
            if e.kind()
                == async_nats::jetstream::stream::LastRawMessageErrorKind::NoMessageFound =>
        {
            Ok(None)
        }
        Err(e) => Err(LinkError::js(format!("image {subject}"), e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_image_message_is_read_only_when_subject_headers_and_bytes_agree() {
        let img = EncodedImage::from_file("image/png", vec![1, 2, 3]);
        let names = Names::new("P");
        let subject = names.image_subject("run.1", &img.hash());
        let mut h = async_nats::HeaderMap::new();
        h.insert(MIME_HEADER, "image/png");
        h.insert(RUN_HEADER, "run.1");
        let (run, got) = read_image(&subject, Some(&h), &[1, 2, 3]);
        assert_eq!(run, "run.1");
        assert_eq!(*got.unwrap(), img);
        // Other bytes than the subject's hash.
        let e = read_image(&subject, Some(&h), &[9]).1.unwrap_err();
        assert!(e.to_string().contains("SHA-256"), "{e}");
        // Another run than the subject's.
        let mut other = h.clone();
        other.insert(RUN_HEADER, "run.2");
        let e = read_image(&subject, Some(&other), &[1, 2, 3])
            .1
            .unwrap_err();
        assert!(e.to_string().contains("run.2"), "{e}");
        // No type.
        assert!(read_image(&subject, None, &[1, 2, 3]).1.is_err());
    }
}
