//! What the agent saw at a step: the step view the store keeps for reports (position, the
//! forward view and the top-down map, both encoded on the background pool and kept by hash when
//! `runtime.transcript_images` is on) and the [`StepSight`] the dashboard's episode view shows.

use super::{Driver, ProgressEvent};
use crate::live::{LiveMap, SightDecision, SightFrontier, StepSight};
use crate::record::StepView;
use crate::spec::SubtaskSpec;
use scope_vlm::encode::EncodedImage;
use scope_vlm::{CallKind, Image};
use std::sync::Arc;
use tokio::task::JoinHandle;

/// A step view's images being encoded on the [`crate::background`] pool: (forward view, map).
pub(super) type PendingImages = JoinHandle<
    Result<(Option<Arc<EncodedImage>>, Option<Arc<EncodedImage>>), Box<dyn std::any::Any + Send>>,
>;

impl Driver<'_> {
    /// Records this step's view: where the agent stands and, with `runtime.transcript_images`,
    /// its forward view (encoded like a VLM image) and `map` (PNG), encoded off the driver's
    /// task. Also publishes the step's [`StepSight`].
    pub(super) fn record_view(
        &mut self,
        sub: &SubtaskSpec,
        forward: Option<Arc<Image>>,
        frontiers: Vec<SightFrontier>,
        map: Option<Arc<LiveMap>>,
    ) {
        let cfg = &self.ctx.cfg;
        let view = StepView {
            subtask: self.subtask,
            step: self.step,
            position: [self.pos.x, self.pos.y, self.pos.z],
            yaw_rad: self.yaw,
            view: None,
            map: None,
        };
        let pending = cfg.runtime.transcript_images.then(|| {
            let encoder = self.ctx.gateway.encoder().clone();
            let (forward, map) = (forward.clone(), map);
            let px = cfg.runtime.map_px_per_cell;
            tokio::spawn(crate::background::run(move || {
                let view = forward.and_then(|f| match encoder.encode(&f) {
                    Ok(e) => Some(e),
                    Err(e) => {
                        tracing::warn!(error = %e, "step view not stored");
                        None
                    }
                });
                let png = map.map(|m| scope_core::phase::phase("step_map", || m.render_png(px)));
                let map = png.and_then(|png| match png {
                    Ok(png) => Some(Arc::new(EncodedImage::from_file("image/png", png))),
                    Err(e) => {
                        tracing::warn!(error = %e, "step map not stored");
                        None
                    }
                });
                (view, map)
            }))
        });
        self.views.push((view, pending));
        let decision = self
            .exchanges
            .iter()
            .rev()
            .take_while(|((step, _), _)| *step == self.step)
            .find(|(_, x)| {
                x.kind == CallKind::DecisionGoat.as_str()
                    || x.kind == CallKind::DecisionEqa.as_str()
            })
            .map(|(_, x)| SightDecision {
                kind: x.kind.clone(),
                prompt: x.prompt_text.clone(),
                // All or none: the `n`-th image must stay `<image n>`.
                images: x
                    .image_hashes
                    .iter()
                    .map(|h| self.images.get(h).cloned())
                    .collect::<Option<Vec<_>>>()
                    .unwrap_or_default(),
                answer: if x.status == "ok" {
                    x.response_text.clone()
                } else {
                    x.status.clone()
                },
            });
        let goal = sub.goal.shown().to_owned();
        self.ctx
            .progress
            .event(ProgressEvent::Sight(Arc::new(StepSight {
                episode: self.spec.index,
                subtask: self.subtask,
                step: self.step,
                goal,
                view: forward,
                frontiers,
                decision,
            })));
    }

    /// Waits for the step views' images and keeps them by hash.
    pub(super) async fn finish_views(&mut self) {
        let mut views = std::mem::take(&mut self.views);
        for (view, pending) in &mut views {
            let Some(task) = pending.take() else { continue };
            match task.await {
                Ok(Ok((v, m))) => {
                    view.view = v.as_ref().map(|e| e.hash());
                    view.map = m.as_ref().map(|e| e.hash());
                    for img in v.into_iter().chain(m) {
                        self.keep_image(img);
                    }
                }
                Ok(Err(p)) => tracing::warn!(
                    step = view.step,
                    panic = %crate::supervise::panic_message(&*p),
                    "step view images lost"
                ),
                Err(e) => tracing::warn!(step = view.step, error = %e, "step view images lost"),
            }
        }
        self.views = views;
    }
}
