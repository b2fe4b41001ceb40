//! Recording: the VLM exchanges of an episode (their transcripts, with the images kept once
//! per episode by hash) and the decision rows of a subtask.

use super::{Driver, ProgressEvent};
use crate::messages::CallRecord;
use crate::record::{DecisionRow, ExchangeRecord};
use scope_agent::step::RecordedChoice;
use scope_vlm::encode::EncodedImage;
use std::sync::Arc;

impl Driver<'_> {
    /// Logs a VLM exchange under (step, call id); it is numbered when the episode ends. Its
    /// images are kept (once each) when `runtime.transcript_images` is on.
    pub(super) fn record_exchange(&mut self, call: CallRecord) {
        let out = &call.outcome;
        let image_hashes = call.transcript.image_hashes();
        for img in call.transcript.images {
            self.keep_image(img);
        }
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
                prompt_text: call.transcript.prompt,
                image_hashes,
                request_hash: call.request_hash.map(|h| h.to_string()).unwrap_or_default(),
            },
        ));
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
