//! The progress bars of `scope eval`: episodes, subtasks, and the VLM line (calls in flight,
//! calls, tokens, cost), fed by the driver's [`Progress`] events; plain lines instead when
//! stderr is not a terminal.

use indicatif::ProgressBar;
use scope_runtime::driver::{Progress, ProgressEvent};
use std::sync::atomic::{AtomicU64, Ordering};

/// The bars and counters of one run.
#[derive(Debug)]
pub(super) struct Bars {
    pub(super) episodes: ProgressBar,
    pub(super) subtasks: ProgressBar,
    pub(super) vlm: ProgressBar,
    pub(super) in_flight: AtomicU64,
    pub(super) calls: AtomicU64,
    pub(super) tokens: AtomicU64,
    pub(super) cost_micro: AtomicU64,
    pub(super) plain: bool,
}

impl Bars {
    fn vlm_message(&self) {
        self.vlm.set_message(format!(
            "VLM: {} in flight, {} calls, {} tokens, ${:.4}",
            self.in_flight.load(Ordering::Relaxed),
            self.calls.load(Ordering::Relaxed),
            self.tokens.load(Ordering::Relaxed),
            self.cost_micro.load(Ordering::Relaxed) as f64 / 1e6
        ));
    }
}

impl Progress for Bars {
    fn event(&self, e: ProgressEvent<'_>) {
        match e {
            ProgressEvent::EpisodeStarted { .. }
            | ProgressEvent::Step { .. }
            | ProgressEvent::Map(_)
            | ProgressEvent::Sight(_)
            | ProgressEvent::Image { .. } => {}
            ProgressEvent::CallStarted(_) => {
                self.in_flight.fetch_add(1, Ordering::Relaxed);
                self.vlm_message();
            }
            ProgressEvent::CallFinished {
                tokens, cost_usd, ..
            } => {
                self.in_flight.fetch_sub(1, Ordering::Relaxed);
                self.calls.fetch_add(1, Ordering::Relaxed);
                self.tokens.fetch_add(tokens, Ordering::Relaxed);
                self.cost_micro
                    .fetch_add((cost_usd * 1e6).round() as u64, Ordering::Relaxed);
                self.vlm_message();
            }
            ProgressEvent::SubtaskFinished(r) => {
                self.subtasks.inc(1);
                if self.plain {
                    eprintln!(
                        "subtask done: episode {} subtask {} ({}) {} in {} steps",
                        r.episode_index,
                        r.subtask,
                        r.goal_type.as_str(),
                        match r.success {
                            Some(true) => "succeeded",
                            Some(false) => "failed",
                            None => "unreachable goal (not scored)",
                        },
                        r.steps
                    );
                }
            }
        }
    }
}
