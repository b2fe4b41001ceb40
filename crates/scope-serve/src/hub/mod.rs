//! Live state shared by the run manager and the HTTP side: per-run progress counters, the
//! latest live map of every running episode (with its PNG rendered once per step, on demand),
//! the latest sight of every running episode (`sight`: its forward view, frontier pictures and
//! last decision, the pictures encoded as JPEG only when a viewer asks), VLM calls in flight and
//! latency by kind, recent errors, and the event stream the SSE route and the pages read. It
//! also emits the daemon's Prometheus gauges and counters (`scope_episodes_*`,
//! `scope_run_queue_depth`). When the daemon coordinates a cluster it keeps the table of the
//! cluster's workers too (`workers`: heartbeats, results recorded, throughput; the
//! `scope_cluster_worker*` series), and the live maps of the episodes they run beside the local
//! ones (`remote`: PNGs rendered by the workers, bounded, dropped when their episode is
//! recorded or silent too long).

use scope_runtime::driver::{Progress, ProgressEvent};
use scope_runtime::live::{LiveFrontier, LiveMap};
use scope_runtime::record::{EpisodeRecord, EpisodeStatus};
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard};
use tokio::sync::broadcast;

pub(crate) mod remote;
mod sight;
pub mod workers;

use sight::SightEntry;
pub use sight::{
    LiveSight, SightDecisionView, SightError, SightFrontierView, SightImage, SightPicture,
};
use workers::{BeatChange, WorkerList, WorkerTable};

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

#[derive(Default)]
struct Inner {
    runs: BTreeMap<String, RunProgress>,
    live: BTreeMap<(String, u32), LiveEntry>,
    /// The maps of episodes running on the cluster's workers (`None` unless the daemon
    /// coordinates a cluster).
    remote: Option<remote::RemoteMaps>,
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
    /// The cluster's workers; `None` unless the daemon coordinates a cluster.
    workers: Mutex<Option<WorkerTable>>,
}

impl std::fmt::Debug for Inner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Inner")
            .field("runs", &self.runs.len())
            .field("live", &self.live.len())
            .field("remote", &self.remote.as_ref().map(|r| r.maps().count()))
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
            workers: Mutex::new(None),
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
            if let Some(t) = g.remote.as_mut() {
                t.handle_run_stopped(run);
            }
        } else if let Some(t) = self.lock().remote.as_mut() {
            t.handle_run_running(run);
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
        self.recorded(run, rec, true);
    }

    /// An episode a cluster worker ran was committed: as [`Hub::episode_recorded`], but the
    /// process-wide running gauge was never raised for it here.
    pub fn remote_episode_recorded(&self, run: &str, rec: &EpisodeRecord) {
        self.recorded(run, rec, false);
    }

    fn recorded(&self, run: &str, rec: &EpisodeRecord, local: bool) {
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
            if let Some(t) = g.remote.as_mut() {
                t.handle_recorded(run, rec.index);
            }
        }
        if local {
            metrics::gauge!("scope_episodes_running").decrement(1.0);
        }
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

    /// The live views of every running episode (local and, in cluster mode, remote), by run
    /// and episode.
    pub fn live_views(&self) -> Vec<LiveView> {
        let mut g = self.lock();
        let Inner {
            live,
            remote: table,
            ..
        } = &mut *g;
        let mut views: Vec<LiveView> = live
            .iter()
            .map(|((run, ep), e)| view(run, *ep, &e.map))
            .collect();
        if let Some(t) = table.as_mut() {
            t.poll_stale(std::time::Instant::now());
            // A local map of the same episode wins (none is expected: a coordinator runs none).
            let remote_views = t
                .maps()
                .map(remote::RemoteMap::view)
                .filter(|v| !live.contains_key(&(v.run.clone(), v.episode)));
            views.extend(remote_views);
            views.sort_by(|a, b| (&a.run, a.episode).cmp(&(&b.run, b.episode)));
        }
        views
    }

    /// The live view of one episode.
    pub fn live_view(&self, run: &str, episode: u32) -> Option<LiveView> {
        let mut g = self.lock();
        if let Some(e) = g.live.get(&(run.to_owned(), episode)) {
            return Some(view(run, episode, &e.map));
        }
        let t = g.remote.as_mut()?;
        t.poll_stale(std::time::Instant::now());
        t.get(run, episode).map(remote::RemoteMap::view)
    }

    /// The live map image of one episode (PNG), rendered once per step.
    ///
    /// # Errors
    /// A message when the image cannot be encoded; `Ok(None)` when the episode has no live map.
    pub fn live_png(&self, run: &str, episode: u32) -> Result<Option<Arc<Vec<u8>>>, String> {
        let key = (run.to_owned(), episode);
        let map = {
            let mut g = self.lock();
            let Some(e) = g.live.get(&key) else {
                // A remote episode's map comes rendered.
                let Some(t) = g.remote.as_mut() else {
                    return Ok(None);
                };
                t.poll_stale(std::time::Instant::now());
                return Ok(t.get(run, episode).map(remote::RemoteMap::png));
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

    /// Starts keeping the live maps the cluster's workers send ([`remote`]): the daemon
    /// coordinates a cluster from now on.
    fn watch_remote_maps(&self) {
        self.lock().remote.get_or_insert_with(Default::default);
    }

    /// A live map of an episode running on a worker arrived (dropped unless
    /// [`Hub::watch_remote_maps`] was called, its run is running and its episode not recorded).
    fn remote_map(&self, frame: scope_cluster::LiveFrame) {
        let (run, episode, step) = (
            frame.header.run.clone(),
            frame.header.episode,
            frame.header.step,
        );
        let taken = match self.lock().remote.as_mut() {
            Some(t) => t.handle_map(frame, std::time::Instant::now()),
            None => remote::Taken::Ignored("the daemon coordinates no cluster"),
        };
        if let remote::Taken::Ignored(why) = taken {
            tracing::debug!(run, episode, step, why, "cluster: live map dropped");
        }
    }

    fn lock_workers(&self) -> MutexGuard<'_, Option<WorkerTable>> {
        self.workers.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Starts the table of the cluster's workers, which beat every `heartbeat`
    /// (`cluster.heartbeat_s`): the daemon coordinates a cluster from now on.
    pub fn watch_workers(&self, heartbeat: std::time::Duration) {
        *self.lock_workers() = Some(WorkerTable::new(heartbeat));
    }

    /// A worker's heartbeat arrived (ignored unless [`Hub::watch_workers`] was called).
    pub fn worker_beat(&self, beat: scope_cluster::WorkerBeat) {
        let now = std::time::Instant::now();
        let id = beat.worker.clone();
        let (change, view, counts) = {
            let mut g = self.lock_workers();
            let Some(t) = g.as_mut() else { return };
            let change = t.handle_beat(beat, now);
            (change, t.view(&id, now), t.counts(now))
        };
        match change {
            BeatChange::Joined => tracing::info!(worker = %id, "cluster: worker joined"),
            BeatChange::Back => tracing::info!(worker = %id, "cluster: lost worker is back"),
            BeatChange::Restarted => {
                tracing::info!(worker = %id, "cluster: worker restarted (its counters were reset)");
            }
            BeatChange::Beat => {}
            BeatChange::Ignored(why) => {
                tracing::debug!(why, "cluster: worker heartbeat ignored");
            }
        }
        if let Some(v) = view {
            workers::export_metrics(counts, std::slice::from_ref(&v));
        }
    }

    /// The coordinator recorded a result that `worker` ran.
    pub fn worker_recorded(&self, worker: &str) {
        let counted = match self.lock_workers().as_mut() {
            Some(t) => t.handle_recorded(worker, std::time::Instant::now()),
            None => false,
        };
        if counted {
            metrics::counter!("scope_cluster_worker_results_total", "worker" => worker.to_owned())
                .increment(1);
        }
    }

    /// The cluster's workers now (`cluster: false` and none unless the daemon coordinates one).
    pub fn workers(&self) -> WorkerList {
        let now = std::time::Instant::now();
        let g = self.lock_workers();
        WorkerList {
            cluster: g.is_some(),
            lost_after_s: g.as_ref().map(|t| t.lost_after().as_secs_f64()),
            throughput_window_s: workers::THROUGHPUT_WINDOW.as_secs_f64(),
            workers: g.as_ref().map(|t| t.views(now)).unwrap_or_default(),
        }
    }

    /// Sets every worker series to now (heartbeat ages move) and logs workers that turned lost:
    /// called every heartbeat period and before `/metrics` renders.
    pub fn refresh_workers(&self) {
        let now = std::time::Instant::now();
        let (lost, views, counts) = {
            let mut g = self.lock_workers();
            let Some(t) = g.as_mut() else { return };
            (t.poll_lost(now), t.views(now), t.counts(now))
        };
        for (id, silent) in lost {
            tracing::warn!(
                worker = %id,
                silent_s = silent.as_secs_f64(),
                "cluster: worker lost (no heartbeat)"
            );
        }
        workers::export_metrics(counts, &views);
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
        map_url: map_url(run, episode, m.step),
    }
}

/// The path of an episode's live map at `step` (the step makes each step's URL its own).
fn map_url(run: &str, episode: u32, step: u32) -> String {
    format!("/api/runs/{run}/episodes/{episode}/map.png?step={step}")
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
            // The record brings its images to the store.
            ProgressEvent::Image { .. } => {}
        }
    }
}
