//! Recording: the VLM exchanges of an episode and the decision rows of a subtask.

use super::Driver;
use crate::messages::CallOutcome;
use crate::record::{DecisionRow, ExchangeRecord};
use scope_agent::step::{CallId, RecordedChoice};

impl Driver<'_> {
    /// Logs a VLM exchange under (step, call id); it is numbered when the episode ends.
    pub(super) fn record_exchange(&mut self, id: CallId, out: &CallOutcome, hashes: Vec<String>) {
        self.exchanges.push((
            (self.step, id),
            ExchangeRecord {
                seq: 0,
                kind: out.kind.as_str().to_owned(),
                latency_s: out.latency_s,
                prompt_tokens: u64::from(out.prompt_tokens),
                completion_tokens: u64::from(out.completion_tokens),
                status: match &out.text {
                    Ok(_) => "ok".to_owned(),
                    Err(e) => format!("error: {e}"),
                },
                response_text: out.text.clone().unwrap_or_default(),
                image_hashes: hashes,
            },
        ));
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
