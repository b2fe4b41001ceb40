//! Live state shared by the run manager and the HTTP side: per-run progress counters, the
//! latest live map of every running episode (with its PNG rendered once per step, on demand),
//! the latest sight of every running episode (its forward view, frontier pictures and last
//! decision, the pictures encoded as JPEG only when a viewer asks, once per step), VLM calls in
//! flight and latency by kind, recent errors, and the event stream the SSE route
//! and the dashboard read. It also emits the daemon's Prometheus gauges and counters
//! (`scope_episodes_*`, `scope_run_queue_depth`).

use scope_runtime::driver::{Progress, ProgressEvent};
use scope_runtime::live::{LiveFrontier, LiveMap, SightDecision, StepSight};
use scope_runtime::record::{EpisodeRecord, EpisodeStatus};
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard};
use tokio::sync::broadcast;

/// One live event, as sent on the SSE stream (`data:` is its JSON).
#[derive(Clone, Debug, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Event {
    /// A run changed state (`queued`, `running`, `finished`, `failed`, `cancelled`,
    /// `interrupted`).
    RunStatus {
        /// Run id.
        run: String,
        /// New state.
        status: String,
        /// Why, for failures.
        #[serde(skip_serializing_if = "Option::is_none")]
        reason: Option<String>,
    },
    /// An episode started.
    EpisodeStarted {
        /// Run id.
        run: String,
        /// Queue index.
        episode: u32,
    },
    /// A running episode has a new sight (its episode page refetches it).
    Sight {
        /// Run id.
        run: String,
        /// Queue index.
        episode: u32,
        /// The episode's global step the sight is of.
        step: u32,
    },
    /// An episode took a step.
    Step {
        /// Run id.
        run: String,
        /// Queue index.
        episode: u32,
        /// Steps of the run so far.
        steps: u64,
    },
    /// A subtask ended.
    SubtaskFinished {
        /// Run id.
        run: String,
        /// Queue index.
        episode: u32,
        /// Subtask index.
        subtask: usize,
        /// Goal type.
        goal_type: String,
        /// Success (None: not scored).
        success: Option<bool>,
        /// Steps taken.
        steps: u32,
    },
    /// An episode ended and is recorded.
    EpisodeFinished {
        /// Run id.
        run: String,
        /// Queue index.
        episode: u32,
        /// `finished` or `failed`.
        status: String,
        /// The failure reason.
        #[serde(skip_serializing_if = "Option::is_none")]
        reason: Option<String>,
    },
}

impl Event {
    /// The run the event belongs to.
    pub fn run(&self) -> &str {
        match self {
            Event::RunStatus { run, .. }
            | Event::EpisodeStarted { run, .. }
            | Event::Sight { run, .. }
            | Event::Step { run, .. }
            | Event::SubtaskFinished { run, .. }
            | Event::EpisodeFinished { run, .. } => run,
        }
    }
}

/// Progress of one run, as the dashboard shows it.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RunProgress {
    /// Episodes in the run.
    pub episodes_total: u32,
    /// Episodes recorded (before this start included).
    pub episodes_done: u32,
    /// Episodes recorded as failed.
    pub episodes_failed: u32,
    /// Episodes running now.
    pub episodes_running: u32,
    /// Subtasks finished in this process.
    pub subtasks_done: u64,
    /// Steps taken in this process.
    pub steps: u64,
    /// VLM calls in flight.
    pub calls_in_flight: u64,
    /// VLM calls finished.
    pub calls: u64,
    /// VLM calls failed for good.
    pub calls_failed: u64,
    /// Tokens (prompt + completion).
    pub tokens: u64,
    /// Cost (USD).
    pub cost_usd: f64,
}

/// Latency of one call kind (seconds).
#[derive(Clone, Debug, Default, Serialize)]
pub struct KindLatency {
    /// Calls.
    pub calls: u64,
    /// Mean latency.
    pub mean_s: f64,
    /// Largest latency.
    pub max_s: f64,
}

/// A recent error.
#[derive(Clone, Debug, Serialize)]
pub struct ErrorEntry {
    /// Seconds since the Unix epoch.
    pub at_unix_s: u64,
    /// The run, if any.
    pub run: Option<String>,
    /// What happened.
    pub message: String,
}

/// The live map of a running episode, as JSON (the image is served separately).
#[derive(Clone, Debug, Serialize)]
pub struct LiveView {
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
    /// Agent position `[x, y, z]` (habitat frame, metres).
    pub agent: [f32; 3],
    /// Frontiers with ids and values.
    pub frontiers: Vec<LiveFrontier>,
    /// Path of the map image.
    pub map_url: String,
}

struct LiveEntry {
    map: Arc<LiveMap>,
    png: Option<(u32, Arc<Vec<u8>>)>,
}

/// The latest sight of a running episode and the JPEGs already encoded from it.
struct SightEntry {
    sight: Arc<StepSight>,
    /// The last decision seen and its step (a walking step keeps the one before).
    decision: Option<(u32, SightDecision)>,
    /// The forward view's JPEG and the step it is of.
    view: Option<(u32, Arc<[u8]>)>,
    /// Frontier JPEGs by frontier id, with the id of the image they were encoded from.
    frontiers: BTreeMap<u32, (scope_vlm::ImageId, Arc<[u8]>)>,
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

/// Why a live picture could not be served.
#[derive(Debug, thiserror::Error)]
pub enum SightError {
    /// The image's pixel buffer does not match its size.
    #[error("image {0}: the pixel buffer does not match its size")]
    Buffer(scope_vlm::ImageId),
    /// The JPEG encoder failed.
    #[error("image {id}: JPEG encoding failed: {message}")]
    Encode {
        /// The image.
        id: scope_vlm::ImageId,
        /// The encoder's message.
        message: String,
    },
}

/// JPEG quality of live pictures.
const SIGHT_JPEG_QUALITY: u8 = 85;

/// `img` as a JPEG at its own size.
fn jpeg(img: &scope_vlm::Image) -> Result<Arc<[u8]>, SightError> {
    use image::ImageEncoder as _;
    let expected = (img.width as usize) * (img.height as usize) * 3;
    if img.rgb.len() != expected || expected == 0 {
        return Err(SightError::Buffer(img.id));
    }
    let mut out = Vec::with_capacity(expected / 8 + 1024);
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, SIGHT_JPEG_QUALITY)
        .write_image(
            &img.rgb,
            img.width,
            img.height,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| SightError::Encode {
            id: img.id,
            message: e.to_string(),
        })?;
    Ok(out.into())
}

#[derive(Default)]
struct Inner {
    runs: BTreeMap<String, RunProgress>,
    live: BTreeMap<(String, u32), LiveEntry>,
    sights: BTreeMap<(String, u32), SightEntry>,
    latency: BTreeMap<String, KindLatency>,
    errors: VecDeque<ErrorEntry>,
    queue_depth: usize,
}

/// The shared live state (one per daemon).
#[derive(Debug)]
pub struct Hub {
    inner: Mutex<Inner>,
    events: broadcast::Sender<Arc<Event>>,
    max_errors: usize,
    px_per_cell: u32,
}

impl std::fmt::Debug for Inner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Inner")
            .field("runs", &self.runs.len())
            .field("live", &self.live.len())
            .field("sights", &self.sights.len())
            .finish_non_exhaustive()
    }
}

fn now_s() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

impl Hub {
    /// A hub whose SSE subscribers buffer `event_buffer` events, keeping `max_errors` errors and
    /// drawing maps at `px_per_cell`.
    pub fn new(event_buffer: usize, max_errors: usize, px_per_cell: u32) -> Arc<Self> {
        Arc::new(Self {
            inner: Mutex::new(Inner::default()),
            events: broadcast::channel(event_buffer.max(16)).0,
            max_errors,
            px_per_cell,
        })
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A receiver of every event from now on.
    pub fn subscribe(&self) -> broadcast::Receiver<Arc<Event>> {
        self.events.subscribe()
    }

    /// Sends an event to every subscriber (none listening is fine).
    pub fn publish(&self, event: Event) {
        let _ = self.events.send(Arc::new(event));
    }

    /// Records an error for the dashboard (and logs it).
    pub fn error(&self, run: Option<&str>, message: impl Into<String>) {
        let message = message.into();
        tracing::warn!(run, %message, "daemon error");
        let mut g = self.lock();
        g.errors.push_back(ErrorEntry {
            at_unix_s: now_s(),
            run: run.map(str::to_owned),
            message,
        });
        while g.errors.len() > self.max_errors {
            g.errors.pop_front();
        }
    }

    /// A run changed state.
    pub fn run_status(&self, run: &str, status: &str, reason: Option<String>) {
        if let Some(r) = &reason
            && status == "failed"
        {
            self.error(Some(run), format!("run failed: {r}"));
        }
        if status != "running" {
            let mut g = self.lock();
            if let Some(p) = g.runs.get_mut(run) {
                p.episodes_running = 0;
                p.calls_in_flight = 0;
            }
            g.live.retain(|(r, _), _| r != run);
            g.sights.retain(|(r, _), _| r != run);
        }
        self.publish(Event::RunStatus {
            run: run.to_owned(),
            status: status.to_owned(),
            reason,
        });
    }

    /// A run starts (or resumes) with `done` of `total` episodes already recorded, `failed` of
    /// them failed.
    pub fn run_started(&self, run: &str, total: u32, done: u32, failed: u32) {
        self.lock().runs.insert(
            run.to_owned(),
            RunProgress {
                episodes_total: total,
                episodes_done: done,
                episodes_failed: failed,
                ..RunProgress::default()
            },
        );
    }

    /// Sets the number of runs waiting.
    pub fn set_queue_depth(&self, n: usize) {
        self.lock().queue_depth = n;
        metrics::gauge!("scope_run_queue_depth").set(n as f64);
    }

    /// Runs waiting.
    pub fn queue_depth(&self) -> usize {
        self.lock().queue_depth
    }

    /// An episode ended and was recorded.
    pub fn episode_recorded(&self, run: &str, rec: &EpisodeRecord) {
        let (status, reason) = match &rec.status {
            EpisodeStatus::Finished => ("finished", None),
            EpisodeStatus::Failed(r) => ("failed", Some(r.clone())),
        };
        {
            let mut g = self.lock();
            if let Some(p) = g.runs.get_mut(run) {
                p.episodes_done += 1;
                p.episodes_running = p.episodes_running.saturating_sub(1);
                if reason.is_some() {
                    p.episodes_failed += 1;
                }
            }
            g.live.remove(&(run.to_owned(), rec.index));
            g.sights.remove(&(run.to_owned(), rec.index));
        }
        metrics::gauge!("scope_episodes_running").decrement(1.0);
        if let Some(r) = &reason {
            metrics::counter!("scope_episodes_failed_total").increment(1);
            self.error(Some(run), format!("episode {} failed: {r}", rec.index));
        } else {
            metrics::counter!("scope_episodes_finished_total").increment(1);
        }
        self.publish(Event::EpisodeFinished {
            run: run.to_owned(),
            episode: rec.index,
            status: status.to_owned(),
            reason,
        });
    }

    /// Episodes of `run` that were running when it was stopped (their gauge goes back down).
    pub fn episodes_dropped(&self, run: &str) {
        let n = self.lock().runs.get(run).map_or(0, |p| p.episodes_running);
        metrics::gauge!("scope_episodes_running").decrement(f64::from(n));
    }

    /// Progress of every run this process has started.
    pub fn progress(&self) -> BTreeMap<String, RunProgress> {
        self.lock().runs.clone()
    }

    /// Progress of one run.
    pub fn run_progress(&self, run: &str) -> Option<RunProgress> {
        self.lock().runs.get(run).cloned()
    }

    /// Latency by call kind.
    pub fn latency(&self) -> BTreeMap<String, KindLatency> {
        self.lock().latency.clone()
    }

    /// Recent errors, oldest first.
    pub fn errors(&self) -> Vec<ErrorEntry> {
        self.lock().errors.iter().cloned().collect()
    }

    /// The live views of every running episode.
    pub fn live_views(&self) -> Vec<LiveView> {
        self.lock()
            .live
            .iter()
            .map(|((run, ep), e)| view(run, *ep, &e.map))
            .collect()
    }

    /// The live view of one episode.
    pub fn live_view(&self, run: &str, episode: u32) -> Option<LiveView> {
        self.lock()
            .live
            .get(&(run.to_owned(), episode))
            .map(|e| view(run, episode, &e.map))
    }

    /// The live map image of one episode (PNG), rendered once per step.
    ///
    /// # Errors
    /// A message when the image cannot be encoded; `Ok(None)` when the episode has no live map.
    pub fn live_png(&self, run: &str, episode: u32) -> Result<Option<Arc<Vec<u8>>>, String> {
        let key = (run.to_owned(), episode);
        let map = {
            let g = self.lock();
            let Some(e) = g.live.get(&key) else {
                return Ok(None);
            };
            if let Some((step, png)) = &e.png
                && *step == e.map.step
            {
                return Ok(Some(png.clone()));
            }
            e.map.clone()
        };
        let png = Arc::new(
            map.render_png(self.px_per_cell)
                .map_err(|e| e.to_string())?,
        );
        if let Some(e) = self.lock().live.get_mut(&key)
            && e.map.step == map.step
        {
            e.png = Some((map.step, png.clone()));
        }
        Ok(Some(png))
    }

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
                        .map(|i| format!("{base}/frontier/{}.jpg?image={}", f.id, i.id)),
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
                        && *was == img.id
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
                        e.frontiers.insert(id, (raw.id, data.clone()));
                    }
                }
                _ => {}
            }
        }
        Ok(Some(jpeg_of(data)))
    }

    /// Keeps `sight` as its episode's latest (with the last decision, when it has none).
    fn keep_sight(&self, run: &str, sight: Arc<StepSight>) {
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

    /// The progress sink of one run.
    pub fn progress_sink(self: &Arc<Self>, run: &str) -> Arc<dyn Progress> {
        Arc::new(RunSink {
            run: run.to_owned(),
            hub: self.clone(),
        })
    }
}

fn view(run: &str, episode: u32, m: &LiveMap) -> LiveView {
    LiveView {
        run: run.to_owned(),
        episode,
        step: m.step,
        subtask: m.subtask,
        goal: m.goal.clone(),
        agent: [m.agent.x, m.agent.y, m.agent.z],
        frontiers: m.frontiers.clone(),
        map_url: format!("/api/runs/{run}/episodes/{episode}/map.png?step={}", m.step),
    }
}

/// The [`Progress`] of one run: updates the hub and the metrics.
#[derive(Debug)]
struct RunSink {
    run: String,
    hub: Arc<Hub>,
}

impl Progress for RunSink {
    fn event(&self, event: ProgressEvent<'_>) {
        let hub = &self.hub;
        match event {
            ProgressEvent::EpisodeStarted { index } => {
                if let Some(p) = hub.lock().runs.get_mut(&self.run) {
                    p.episodes_running += 1;
                }
                metrics::gauge!("scope_episodes_running").increment(1.0);
                hub.publish(Event::EpisodeStarted {
                    run: self.run.clone(),
                    episode: index,
                });
            }
            ProgressEvent::Step { index } => {
                let steps = {
                    let mut g = hub.lock();
                    g.runs.get_mut(&self.run).map_or(0, |p| {
                        p.steps += 1;
                        p.steps
                    })
                };
                hub.publish(Event::Step {
                    run: self.run.clone(),
                    episode: index,
                    steps,
                });
            }
            ProgressEvent::CallStarted(_) => {
                if let Some(p) = hub.lock().runs.get_mut(&self.run) {
                    p.calls_in_flight += 1;
                }
            }
            ProgressEvent::CallFinished {
                kind,
                tokens,
                cost_usd,
                latency_s,
                failed,
            } => {
                let mut g = hub.lock();
                if let Some(p) = g.runs.get_mut(&self.run) {
                    p.calls_in_flight = p.calls_in_flight.saturating_sub(1);
                    p.calls += 1;
                    p.calls_failed += u64::from(failed);
                    p.tokens += tokens;
                    p.cost_usd += cost_usd;
                }
                let l = g.latency.entry(kind.as_str().to_owned()).or_default();
                l.mean_s = (l.mean_s * l.calls as f64 + latency_s) / (l.calls + 1) as f64;
                l.calls += 1;
                l.max_s = l.max_s.max(latency_s);
            }
            ProgressEvent::SubtaskFinished(r) => {
                if let Some(p) = hub.lock().runs.get_mut(&self.run) {
                    p.subtasks_done += 1;
                }
                hub.publish(Event::SubtaskFinished {
                    run: self.run.clone(),
                    episode: r.episode_index,
                    subtask: r.subtask,
                    goal_type: r.goal_type.as_str().to_owned(),
                    success: r.success,
                    steps: r.steps,
                });
            }
            ProgressEvent::Map(m) => {
                hub.lock().live.insert(
                    (self.run.clone(), m.episode),
                    LiveEntry { map: m, png: None },
                );
            }
            ProgressEvent::Sight(s) => {
                let (episode, step) = (s.episode, s.step);
                hub.keep_sight(&self.run, s);
                hub.publish(Event::Sight {
                    run: self.run.clone(),
                    episode,
                    step,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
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
}
