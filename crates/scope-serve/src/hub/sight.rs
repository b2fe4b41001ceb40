//! The sights of running episodes, for the episode page: the latest [`StepSight`] of each
//! (the last decision carried over steps that only walk), as JSON with picture paths, and its
//! pictures — the forward view and frontier pictures encoded as JPEG on the first ask and kept
//! while they stay the same, decision images as the VLM was sent them.

use super::Hub;
use scope_runtime::live::{SightDecision, StepSight};
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::Arc;

/// The latest sight of a running episode and the JPEGs already encoded from it.
pub(super) struct SightEntry {
    sight: Arc<StepSight>,
    /// The last decision seen and its step (a walking step keeps the one before).
    decision: Option<(u32, SightDecision)>,
    /// The forward view's JPEG and the step it is of.
    view: Option<(u32, Arc<[u8]>)>,
    /// Frontier JPEGs by frontier id, with the content digest of the picture they were encoded
    /// from (a frontier keeps its image id when its snapshot is retaken).
    frontiers: BTreeMap<u32, ([u8; 32], Arc<[u8]>)>,
}

/// One frontier of a live sight, as JSON.
#[derive(Clone, Debug, Serialize)]
pub struct SightFrontierView {
    /// Stable id (the number drawn on the map).
    pub id: u32,
    /// Graph memory's value at it after the step.
    pub value: f32,
    /// Path of its picture (None while it has none).
    pub image_url: Option<String>,
}

/// The last decision of a live sight, as JSON.
#[derive(Clone, Debug, Serialize)]
pub struct SightDecisionView {
    /// The step that asked it.
    pub step: u32,
    /// Call kind (`decision-goat`, `decision-eqa`).
    pub kind: String,
    /// The prompt text; `<image n>` stands for the `n`-th of `image_urls` (from 1).
    pub prompt: String,
    /// The answer text, or `error: <why>`.
    pub answer: String,
    /// Paths of the prompt's images, in order.
    pub image_urls: Vec<String>,
}

/// The latest sight of a running episode, as JSON (pictures are served separately).
#[derive(Clone, Debug, Serialize)]
pub struct LiveSight {
    /// Run id.
    pub run: String,
    /// Queue index.
    pub episode: u32,
    /// Global step.
    pub step: u32,
    /// Subtask index.
    pub subtask: u32,
    /// The goal text.
    pub goal: String,
    /// Path of the forward view (None when the step had none).
    pub view_url: Option<String>,
    /// Path of the live map (None when the episode publishes no live map).
    pub map_url: Option<String>,
    /// The frontiers with their values and pictures, in id order.
    pub frontiers: Vec<SightFrontierView>,
    /// The last decision so far.
    pub decision: Option<SightDecisionView>,
}

/// Which picture of a live sight.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SightPicture {
    /// The forward view.
    View,
    /// The picture of the frontier with this id.
    Frontier(u32),
    /// The `n`-th image of the last decision prompt (from 1, as `<image n>`).
    Decision(usize),
}

/// An encoded picture of a live sight.
#[derive(Clone, Debug)]
pub struct SightImage {
    /// MIME type (`image/jpeg`, or what the VLM was sent for decision images).
    pub mime: &'static str,
    /// The file.
    pub data: Arc<[u8]>,
}

/// Why a live picture could not be served: the encoder's error.
pub type SightError = scope_vlm::encode::EncodeError;

/// JPEG quality of live pictures.
const SIGHT_JPEG_QUALITY: u8 = 85;

/// `img` as a JPEG at its own size.
fn jpeg(img: &scope_vlm::Image) -> Result<Arc<[u8]>, SightError> {
    scope_vlm::encode::jpeg_at_own_size(img, SIGHT_JPEG_QUALITY).map(Arc::from)
}

/// A short tag of a picture's content, so its URL changes when the picture does.
fn short(img: &scope_vlm::Image) -> String {
    scope_vlm::request::hex(&img.content_digest()[..6])
}

impl Hub {
    /// The latest sight of one running episode (None when it is not running or has published
    /// none yet).
    pub fn live_sight(&self, run: &str, episode: u32) -> Option<LiveSight> {
        let g = self.lock();
        let key = (run.to_owned(), episode);
        let e = g.sights.get(&key)?;
        let s = &e.sight;
        let base = format!("/api/runs/{run}/episodes/{episode}/sight");
        let step = s.step;
        Some(LiveSight {
            run: run.to_owned(),
            episode,
            step,
            subtask: s.subtask,
            goal: s.goal.clone(),
            view_url: s
                .view
                .as_ref()
                .filter(|v| v.has_pixels())
                .map(|_| format!("{base}/view.jpg?step={step}")),
            map_url: g.live.get(&key).map(|l| {
                format!(
                    "/api/runs/{run}/episodes/{episode}/map.png?step={}",
                    l.map.step
                )
            }),
            frontiers: s
                .frontiers
                .iter()
                .map(|f| SightFrontierView {
                    id: f.id,
                    value: f.value,
                    image_url: f
                        .image
                        .as_ref()
                        .filter(|i| i.has_pixels())
                        .map(|i| format!("{base}/frontier/{}.jpg?v={}", f.id, short(i))),
                })
                .collect(),
            decision: e.decision.as_ref().map(|(at, d)| SightDecisionView {
                step: *at,
                kind: d.kind.clone(),
                prompt: d.prompt.clone(),
                answer: d.answer.clone(),
                image_urls: (1..=d.images.len())
                    .map(|n| format!("{base}/decision/{n}.jpg?step={at}"))
                    .collect(),
            }),
        })
    }

    /// One picture of a running episode's latest sight: the forward view or a frontier's
    /// picture as JPEG (encoded on the first ask, then kept while it stays the same), or a
    /// decision image as the VLM was sent it.
    ///
    /// # Errors
    /// [`SightError`] when a picture cannot be encoded; `Ok(None)` when the episode is not
    /// running or has no such picture.
    pub fn sight_image(
        &self,
        run: &str,
        episode: u32,
        which: SightPicture,
    ) -> Result<Option<SightImage>, SightError> {
        let key = (run.to_owned(), episode);
        let jpeg_of = |data| SightImage {
            mime: "image/jpeg",
            data,
        };
        let (step, raw) = {
            let g = self.lock();
            let Some(e) = g.sights.get(&key) else {
                return Ok(None);
            };
            let step = e.sight.step;
            match which {
                SightPicture::Decision(n) => {
                    return Ok(e
                        .decision
                        .as_ref()
                        .and_then(|(_, d)| d.images.get(n.checked_sub(1)?))
                        .map(|img| SightImage {
                            mime: img.mime,
                            data: img.data.clone(),
                        }));
                }
                SightPicture::View => {
                    if let Some((at, data)) = &e.view
                        && *at == step
                    {
                        return Ok(Some(jpeg_of(data.clone())));
                    }
                    let Some(v) = e.sight.view.clone() else {
                        return Ok(None);
                    };
                    (step, v)
                }
                SightPicture::Frontier(id) => {
                    let Some(img) = e
                        .sight
                        .frontiers
                        .iter()
                        .find(|f| f.id == id)
                        .and_then(|f| f.image.clone())
                    else {
                        return Ok(None);
                    };
                    if let Some((was, data)) = e.frontiers.get(&id)
                        && was == img.content_digest()
                    {
                        return Ok(Some(jpeg_of(data.clone())));
                    }
                    (step, img)
                }
            }
        };
        let data = jpeg(&raw)?;
        if let Some(e) = self.lock().sights.get_mut(&key) {
            match which {
                SightPicture::View if e.sight.step == step => e.view = Some((step, data.clone())),
                SightPicture::Frontier(id) => {
                    // Pictures of frontiers gone from the sight are dropped.
                    let current = &e.sight.frontiers;
                    e.frontiers
                        .retain(|f, _| current.iter().any(|c| c.id == *f));
                    if current.iter().any(|c| c.id == id) {
                        e.frontiers
                            .insert(id, (*raw.content_digest(), data.clone()));
                    }
                }
                _ => {}
            }
        }
        Ok(Some(jpeg_of(data)))
    }

    /// Keeps `sight` as its episode's latest (with the last decision, when it has none).
    pub(super) fn keep_sight(&self, run: &str, sight: Arc<StepSight>) {
        let key = (run.to_owned(), sight.episode);
        let mut g = self.lock();
        let (last, frontiers) = g
            .sights
            .remove(&key)
            .map_or((None, BTreeMap::new()), |o| (o.decision, o.frontiers));
        let decision = sight.decision.clone().map(|d| (sight.step, d)).or(last);
        g.sights.insert(
            key,
            SightEntry {
                sight,
                decision,
                view: None,
                frontiers,
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hub::Event;
    use scope_runtime::driver::ProgressEvent;
    use scope_runtime::live::SightFrontier;
    use scope_vlm::{Image, ImageId};

    fn picture(id: u64, shade: u8) -> Arc<Image> {
        Arc::new(Image::from_rgb(ImageId(id), 8, 6, vec![shade; 8 * 6 * 3]).unwrap())
    }

    fn sight(step: u32, decision: Option<&str>) -> Arc<StepSight> {
        Arc::new(StepSight {
            episode: 3,
            subtask: 0,
            step,
            goal: "chair".into(),
            view: Some(picture(100 + u64::from(step), 40)),
            frontiers: vec![
                SightFrontier {
                    id: 1,
                    image: Some(picture(7, 90)),
                    value: 2.5,
                },
                SightFrontier {
                    id: 2,
                    image: None,
                    value: 1.0,
                },
            ],
            decision: decision.map(|p| SightDecision {
                kind: "decision-goat".into(),
                prompt: p.into(),
                images: vec![Arc::new(scope_vlm::encode::EncodedImage::from_file(
                    "image/png",
                    vec![1, 2, 3],
                ))],
                answer: "Frontier 1".into(),
            }),
        })
    }

    #[test]
    fn a_walking_step_keeps_the_last_decision_and_sights_end_with_their_episode() {
        let hub = Hub::new(16, 4, 2);
        let sink = hub.progress_sink("r1");
        let mut events = hub.subscribe();
        sink.event(ProgressEvent::Sight(sight(4, Some("pick <image 1>"))));
        sink.event(ProgressEvent::Sight(sight(5, None)));
        let ev = events.try_recv().unwrap();
        assert!(matches!(&*ev, Event::Sight { run, episode: 3, step: 4 } if run == "r1"));
        let s = hub.live_sight("r1", 3).unwrap();
        assert_eq!(s.step, 5);
        let d = s.decision.unwrap();
        assert_eq!((d.step, d.prompt.as_str()), (4, "pick <image 1>"));
        assert_eq!(d.image_urls.len(), 1);
        assert!(s.view_url.unwrap().ends_with("/sight/view.jpg?step=5"));
        assert!(s.map_url.is_none(), "no live map was published");
        assert!(s.frontiers[0].image_url.is_some() && s.frontiers[1].image_url.is_none());
        assert!(hub.live_sight("r1", 4).is_none() && hub.live_sight("r2", 3).is_none());
        hub.run_status("r1", "cancelled", None);
        assert!(hub.live_sight("r1", 3).is_none());
    }

    #[test]
    fn pictures_are_encoded_once_and_decision_images_served_as_sent() {
        let hub = Hub::new(16, 4, 2);
        let sink = hub.progress_sink("r1");
        assert!(
            hub.sight_image("r1", 3, SightPicture::View)
                .unwrap()
                .is_none()
        );
        sink.event(ProgressEvent::Sight(sight(1, Some("p"))));
        let a = hub
            .sight_image("r1", 3, SightPicture::View)
            .unwrap()
            .unwrap();
        let b = hub
            .sight_image("r1", 3, SightPicture::View)
            .unwrap()
            .unwrap();
        assert_eq!(a.mime, "image/jpeg");
        assert!(a.data.starts_with(&[0xFF, 0xD8]), "not a JPEG");
        assert!(Arc::ptr_eq(&a.data, &b.data), "encoded twice");
        let f = hub
            .sight_image("r1", 3, SightPicture::Frontier(1))
            .unwrap()
            .unwrap();
        // The next step shows the same frontier picture: its JPEG is kept.
        sink.event(ProgressEvent::Sight(sight(2, None)));
        let g = hub
            .sight_image("r1", 3, SightPicture::Frontier(1))
            .unwrap()
            .unwrap();
        assert!(Arc::ptr_eq(&f.data, &g.data));
        assert!(
            hub.sight_image("r1", 3, SightPicture::Frontier(2))
                .unwrap()
                .is_none()
        );
        let d = hub
            .sight_image("r1", 3, SightPicture::Decision(1))
            .unwrap()
            .unwrap();
        assert_eq!((d.mime, &d.data[..]), ("image/png", &[1u8, 2, 3][..]));
        for n in [0, 2] {
            assert!(
                hub.sight_image("r1", 3, SightPicture::Decision(n))
                    .unwrap()
                    .is_none()
            );
        }
    }

    #[test]
    fn a_retaken_frontier_snapshot_gets_a_new_picture_and_url() {
        let hub = Hub::new(16, 4, 2);
        let sink = hub.progress_sink("r1");
        sink.event(ProgressEvent::Sight(sight(1, None)));
        let url1 = hub.live_sight("r1", 3).unwrap().frontiers[0]
            .image_url
            .clone();
        let jpeg1 = hub
            .sight_image("r1", 3, SightPicture::Frontier(1))
            .unwrap()
            .unwrap();
        // Same frontier, same image id, new pixels.
        let mut next = (*sight(2, None)).clone();
        next.frontiers[0].image = Some(picture(7, 200));
        sink.event(ProgressEvent::Sight(Arc::new(next)));
        let url2 = hub.live_sight("r1", 3).unwrap().frontiers[0]
            .image_url
            .clone();
        let jpeg2 = hub
            .sight_image("r1", 3, SightPicture::Frontier(1))
            .unwrap()
            .unwrap();
        assert_ne!(url1, url2);
        assert_ne!(jpeg1.data, jpeg2.data);
    }
}
