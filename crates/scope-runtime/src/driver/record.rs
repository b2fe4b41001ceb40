//! Recording: the VLM exchanges of an episode (their transcripts, with the images kept once
//! per episode by hash) and the decision rows of a subtask.

use super::{Driver, ProgressEvent};
use crate::messages::{CallRecord, CallTranscript};
use crate::record::{DecisionRow, ExchangeRecord};
use scope_agent::step::RecordedChoice;
use scope_vlm::encode::EncodedImage;
use scope_vlm::transcript::Transcript;
use std::sync::Arc;

impl Driver<'_> {
    /// Logs a VLM exchange under (step, call id); it is numbered when the episode ends. Its
    /// images are kept (once each) when `runtime.transcript_images` is on. A transcript still
    /// being encoded is filled in by [`Driver::settle_transcripts`].
    pub(super) fn record_exchange(&mut self, call: CallRecord) {
        let out = &call.outcome;
        let (transcript, pending) = match call.transcript {
            CallTranscript::Ready(t) => (t, None),
            CallTranscript::Pending(task) => (Transcript::default(), Some(task)),
        };
        self.exchanges.push((
            (self.step, call.id),
            ExchangeRecord {
                seq: 0,
                subtask: self.subtask,
                step: self.step,
                call: call.id.to_string(),
                kind: out.kind.as_str().to_owned(),
                latency_s: out.latency_s,
                prompt_tokens: u64::from(out.prompt_tokens),
                completion_tokens: u64::from(out.completion_tokens),
                status: match &out.text {
                    Ok(_) => "ok".to_owned(),
                    Err(e) => format!("error: {e}"),
                },
                response_text: out.text.clone().unwrap_or_default(),
                prompt_text: String::new(),
                image_hashes: Vec::new(),
                request_hash: call.request_hash.map(|h| h.to_string()).unwrap_or_default(),
            },
        ));
        let at = self.exchanges.len() - 1;
        match pending {
            None => self.fill_transcript(at, transcript),
            Some(task) => self.pending_transcripts.push((at, task)),
        }
    }

    /// Waits for the transcripts still being encoded of the exchanges `which` selects, and
    /// fills them in (a lost encoding task leaves its exchange without prompt text and images,
    /// with a warning).
    pub(super) async fn settle_transcripts(&mut self, which: impl Fn(&ExchangeRecord) -> bool) {
        let pending = std::mem::take(&mut self.pending_transcripts);
        for (at, task) in pending {
            if !which(&self.exchanges[at].1) {
                self.pending_transcripts.push((at, task));
                continue;
            }
            match task.await {
                Ok(t) => self.fill_transcript(at, t),
                Err(e) => tracing::warn!(
                    step = self.exchanges[at].1.step,
                    call = %self.exchanges[at].1.call,
                    error = %e,
                    "transcript lost"
                ),
            }
        }
    }

    /// Puts `transcript` into exchange `at` (an index into `self.exchanges`) and keeps its
    /// images.
    fn fill_transcript(&mut self, at: usize, transcript: Transcript) {
        let x = &mut self.exchanges[at].1;
        x.image_hashes = transcript.image_hashes();
        x.prompt_text = transcript.prompt;
        for img in transcript.images {
            self.keep_image(img);
        }
    }

    /// Keeps `img` for the store (once per hash), when `runtime.transcript_images` is on, and
    /// reports it the first time ([`ProgressEvent::Image`]).
    pub(super) fn keep_image(&mut self, img: Arc<EncodedImage>) {
        if self.ctx.cfg.runtime.transcript_images
            && let std::collections::btree_map::Entry::Vacant(v) = self.images.entry(img.hash())
        {
            v.insert(img.clone());
            self.ctx.progress.event(ProgressEvent::Image {
                index: self.spec.index,
                image: img,
            });
        }
    }
}

pub(super) fn decision_row(
    step: u32,
    d: &scope_agent::step::DecisionRecord,
    potentials: &[(u32, f32)],
) -> DecisionRow {
    let choice = match &d.choice {
        RecordedChoice::Frontier(f) => format!("frontier {}", f.0),
        RecordedChoice::Snapshot {
            snapshot,
            instance: Some(i),
            ..
        } => format!("object {} (snapshot {snapshot})", i.0),
        RecordedChoice::Snapshot { snapshot, .. } => format!("answer (snapshot {snapshot})"),
        RecordedChoice::Malformed(m) => format!("malformed: {m}"),
    };
    DecisionRow {
        step,
        attempt: d.attempt,
        choice,
        confidence: d.confidence,
        verdict: d.verdict.map(|v| format!("{v:?}").to_lowercase()),
        reason: d.reason.clone(),
        potentials: potentials.to_vec(),
    }
}
