//! The cluster's workers as the coordinator sees them (`scope serve --cluster`): a table keyed
//! by worker id, fed by the workers' heartbeats ([`WorkerBeat`], every `cluster.heartbeat_s` on
//! `<prefix>.workers.<id>`) and by the results the coordinator records, read by
//! `GET /api/workers`, the dashboard's Workers panel and `/metrics`.
//!
//! [`WorkerTable`] is pure: it never reads the clock; every call takes the `now` it is about
//! ([`Instant`], monotonic), so its tests run on virtual time. A worker is
//! [`WorkerState::Lost`] once no beat came for [`LOST_AFTER_BEATS`] heartbeat periods, and
//! alive again with its next beat. A beat whose uptime or counters went backwards is a new
//! process under the same id (a restart): the beat's counters are the new process's, while what
//! the coordinator itself counted (results recorded, throughput) carries on.
//!
//! Throughput is the coordinator's view: the results it recorded from the worker in the last
//! [`THROUGHPUT_WINDOW`] (5 minutes), per minute, averaged over the window, or over the time
//! since the worker was first seen when that is shorter, but never over less than a minute (so
//! a young worker's first result reads as 1 per minute, not as a burst).
//!
//! The table keeps at most [`MAX_WORKERS`] workers (ids come from the network): a new id when it
//! is full replaces the worker lost the longest, or is ignored when none is lost. At the bottom,
//! `follow_heartbeats` is the task that feeds the hub from the coordinator's subscription, and
//! `export_metrics` sets the `scope_cluster_worker*` series.

use super::Hub;
use futures_util::StreamExt as _;
use scope_cluster::WorkerBeat;
use scope_cluster::coordinator::{Coordinator, beat_of};
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Heartbeat periods without a beat after which a worker is listed as lost.
pub const LOST_AFTER_BEATS: u32 = 3;
/// The sliding window of a worker's throughput.
pub const THROUGHPUT_WINDOW: Duration = Duration::from_secs(300);
/// The shortest span a worker's throughput is averaged over.
const MIN_THROUGHPUT_SPAN: Duration = Duration::from_secs(60);
/// Workers the table keeps at most.
pub const MAX_WORKERS: usize = 1024;
/// The longest worker id or host name kept (bytes); a beat with a longer one is ignored.
pub const MAX_NAME_BYTES: usize = 256;

/// Whether a worker is beating.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WorkerState {
    /// A beat came within the last [`LOST_AFTER_BEATS`] heartbeat periods.
    Alive,
    /// None did (it died, hangs, or cannot reach the server).
    Lost,
}

impl WorkerState {
    /// `alive` or `lost`, as in the JSON and the metrics' `state` label.
    pub fn as_str(self) -> &'static str {
        match self {
            WorkerState::Alive => "alive",
            WorkerState::Lost => "lost",
        }
    }
}

/// What one heartbeat changed in the table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BeatChange {
    /// The first beat of this id.
    Joined,
    /// A beat from a worker that was alive.
    Beat,
    /// A beat from a worker that was lost (the same process: its uptime went on).
    Back,
    /// A new process under a known id: its uptime or counters went backwards.
    Restarted,
    /// The beat was not taken: why.
    Ignored(&'static str),
}

/// One worker as the API and the dashboard show it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct WorkerView {
    /// The worker's id (`scope worker --id`, default `HOST-PID`).
    pub id: String,
    /// `alive` or `lost`.
    pub state: WorkerState,
    /// Its host name (none before its first beat: it is known from a result only).
    pub host: Option<String>,
    /// Episodes it runs at once at most, as its last beat said.
    pub parallel: Option<u32>,
    /// Episodes it was running at its last beat.
    pub running: Option<u32>,
    /// Deliveries it finished since its process started, as its last beat said.
    pub finished: Option<u64>,
    /// Deliveries it refused or gave up since its process started, as its last beat said.
    pub refused: Option<u64>,
    /// Its process's uptime at its last beat (seconds).
    pub uptime_s: Option<f64>,
    /// Seconds since its last beat (before its first: since the coordinator first heard of it).
    pub heartbeat_age_s: f64,
    /// Results the coordinator recorded from it (since the coordinator started).
    pub recorded: u64,
    /// Results recorded from it per minute over the last [`THROUGHPUT_WINDOW`] (see the module
    /// doc for the averaging span).
    pub episodes_per_min: f64,
    /// Times a new process took over its id while the coordinator watched.
    pub restarts: u32,
}

#[derive(Debug)]
struct Entry {
    beat: Option<WorkerBeat>,
    first_seen: Instant,
    /// The last beat's arrival (before the first: when the coordinator first heard of it).
    seen: Instant,
    /// Whether [`WorkerTable::poll_lost`] already reported it lost since its last beat.
    lost_reported: bool,
    recorded: u64,
    /// When each result of the last [`THROUGHPUT_WINDOW`] was recorded, oldest first.
    recent: VecDeque<Instant>,
    restarts: u32,
}

impl Entry {
    fn new(now: Instant) -> Self {
        Self {
            beat: None,
            first_seen: now,
            seen: now,
            lost_reported: false,
            recorded: 0,
            recent: VecDeque::new(),
            restarts: 0,
        }
    }
}

/// The coordinator's table of workers (pure: see the module doc).
#[derive(Debug)]
pub struct WorkerTable {
    heartbeat: Duration,
    workers: BTreeMap<String, Entry>,
}

impl WorkerTable {
    /// An empty table for workers that beat every `heartbeat` (`cluster.heartbeat_s`).
    pub fn new(heartbeat: Duration) -> Self {
        Self {
            heartbeat,
            workers: BTreeMap::new(),
        }
    }

    /// How long a worker may stay silent before it is lost.
    pub fn lost_after(&self) -> Duration {
        self.heartbeat * LOST_AFTER_BEATS
    }

    /// Workers in the table.
    pub fn len(&self) -> usize {
        self.workers.len()
    }

    /// Whether the table has no worker.
    pub fn is_empty(&self) -> bool {
        self.workers.is_empty()
    }

    fn state_of(&self, e: &Entry, now: Instant) -> WorkerState {
        if now.saturating_duration_since(e.seen) > self.lost_after() {
            WorkerState::Lost
        } else {
            WorkerState::Alive
        }
    }

    /// Makes room for `id` (known, or a free slot, or the slot of the worker lost the longest).
    fn admit(&mut self, id: &str, now: Instant) -> bool {
        if id.is_empty() || id.len() > MAX_NAME_BYTES {
            return false;
        }
        if self.workers.contains_key(id) || self.workers.len() < MAX_WORKERS {
            return true;
        }
        let oldest_lost = self
            .workers
            .iter()
            .filter(|(_, e)| self.state_of(e, now) == WorkerState::Lost)
            .min_by_key(|(_, e)| e.seen)
            .map(|(k, _)| k.clone());
        match oldest_lost {
            Some(k) => {
                self.workers.remove(&k);
                true
            }
            None => false,
        }
    }

    /// A heartbeat arrived at `now`.
    pub fn handle_beat(&mut self, beat: WorkerBeat, now: Instant) -> BeatChange {
        if beat.worker.is_empty() || beat.worker.len() > MAX_NAME_BYTES {
            return BeatChange::Ignored("the worker id is empty or too long");
        }
        if beat.host.len() > MAX_NAME_BYTES {
            return BeatChange::Ignored("the host name is too long");
        }
        if !self.admit(&beat.worker, now) {
            return BeatChange::Ignored("the table of workers is full");
        }
        let was_lost = self
            .workers
            .get(&beat.worker)
            .map(|e| self.state_of(e, now) == WorkerState::Lost);
        let e = self
            .workers
            .entry(beat.worker.clone())
            .or_insert_with(|| Entry::new(now));
        let change = match (&e.beat, was_lost) {
            (Some(prev), _)
                if beat.uptime_s < prev.uptime_s
                    || beat.finished < prev.finished
                    || beat.refused < prev.refused =>
            {
                e.restarts += 1;
                BeatChange::Restarted
            }
            (Some(_), Some(true)) => BeatChange::Back,
            (Some(_), _) => BeatChange::Beat,
            // Known from a result only, or new.
            (None, _) => BeatChange::Joined,
        };
        e.beat = Some(beat);
        e.seen = now;
        e.lost_reported = false;
        change
    }

    /// The coordinator recorded a result `worker` ran, at `now`. Returns whether the table
    /// counted it (a worker not known yet is added, without a beat, when there is room).
    pub fn handle_recorded(&mut self, worker: &str, now: Instant) -> bool {
        if !self.admit(worker, now) {
            return false;
        }
        let e = self
            .workers
            .entry(worker.to_owned())
            .or_insert_with(|| Entry::new(now));
        e.recorded += 1;
        e.recent.push_back(now);
        while e
            .recent
            .front()
            .is_some_and(|t| now.saturating_duration_since(*t) > THROUGHPUT_WINDOW)
        {
            e.recent.pop_front();
        }
        true
    }

    /// Workers that turned lost since the last call, with how long they have been silent
    /// (each is reported once per silence).
    pub fn poll_lost(&mut self, now: Instant) -> Vec<(String, Duration)> {
        let lost_after = self.lost_after();
        let mut out = Vec::new();
        for (id, e) in &mut self.workers {
            let silent = now.saturating_duration_since(e.seen);
            if silent > lost_after && !e.lost_reported {
                e.lost_reported = true;
                out.push((id.clone(), silent));
            }
        }
        out
    }

    fn view_of(&self, id: &str, e: &Entry, now: Instant) -> WorkerView {
        let in_window = e
            .recent
            .iter()
            .filter(|t| now.saturating_duration_since(**t) <= THROUGHPUT_WINDOW)
            .count();
        let span = now
            .saturating_duration_since(e.first_seen)
            .clamp(MIN_THROUGHPUT_SPAN, THROUGHPUT_WINDOW);
        let b = e.beat.as_ref();
        WorkerView {
            id: id.to_owned(),
            state: self.state_of(e, now),
            host: b.map(|b| b.host.clone()),
            parallel: b.map(|b| b.parallel),
            running: b.map(|b| b.running),
            finished: b.map(|b| b.finished),
            refused: b.map(|b| b.refused),
            uptime_s: b.map(|b| b.uptime_s),
            heartbeat_age_s: now.saturating_duration_since(e.seen).as_secs_f64(),
            recorded: e.recorded,
            episodes_per_min: in_window as f64 / (span.as_secs_f64() / 60.0),
            restarts: e.restarts,
        }
    }

    /// One worker at `now`.
    pub fn view(&self, id: &str, now: Instant) -> Option<WorkerView> {
        self.workers.get(id).map(|e| self.view_of(id, e, now))
    }

    /// Every worker at `now`, by id.
    pub fn views(&self, now: Instant) -> Vec<WorkerView> {
        self.workers
            .iter()
            .map(|(id, e)| self.view_of(id, e, now))
            .collect()
    }

    /// Workers alive and lost at `now`.
    pub fn counts(&self, now: Instant) -> (usize, usize) {
        let alive = self
            .workers
            .values()
            .filter(|e| self.state_of(e, now) == WorkerState::Alive)
            .count();
        (alive, self.workers.len() - alive)
    }
}

/// What `GET /api/workers` answers.
#[derive(Clone, Debug, Serialize)]
pub struct WorkerList {
    /// Whether the daemon coordinates a cluster (`scope serve --cluster`).
    pub cluster: bool,
    /// Seconds of silence after which a worker is lost (none without a cluster).
    pub lost_after_s: Option<f64>,
    /// The window of `episodes_per_min` (seconds).
    pub throughput_window_s: f64,
    /// The workers, by id (none without a cluster).
    pub workers: Vec<WorkerView>,
}

/// Sets the worker series of `/metrics`: `scope_cluster_workers{state}` from `counts`, and per
/// worker of `views` `scope_cluster_worker_running` (0 once it is lost: its last beat's count
/// is no longer true) and `scope_cluster_worker_heartbeat_age_seconds`.
pub(super) fn export_metrics(counts: (usize, usize), views: &[WorkerView]) {
    metrics::gauge!("scope_cluster_workers", "state" => "alive").set(counts.0 as f64);
    metrics::gauge!("scope_cluster_workers", "state" => "lost").set(counts.1 as f64);
    for v in views {
        let running = match v.state {
            WorkerState::Alive => v.running.unwrap_or(0),
            WorkerState::Lost => 0,
        };
        metrics::gauge!("scope_cluster_worker_running", "worker" => v.id.clone())
            .set(f64::from(running));
        metrics::gauge!("scope_cluster_worker_heartbeat_age_seconds", "worker" => v.id.clone())
            .set(v.heartbeat_age_s);
    }
}

/// The task that feeds `hub` the workers' heartbeats from the coordinator's subscription (an
/// unreadable beat is logged at debug and skipped; a lost subscription is made again), and
/// every heartbeat period refreshes the worker series and reports workers that turned lost.
/// Runs until the process ends.
pub(crate) async fn follow_heartbeats(coord: Coordinator, hub: Arc<Hub>, heartbeat: Duration) {
    let mut tick = tokio::time::interval(heartbeat.max(Duration::from_millis(100)));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        let mut beats = match coord.heartbeats().await {
            Ok(s) => s,
            Err(e) => {
                tracing::warn!(error = %e, "cluster: cannot follow worker heartbeats; retrying");
                tokio::time::sleep(Duration::from_secs(2)).await;
                continue;
            }
        };
        loop {
            tokio::select! {
                msg = beats.next() => match msg {
                    Some(msg) => match beat_of(&msg) {
                        Ok(beat) => hub.worker_beat(beat),
                        Err(e) => tracing::debug!(
                            subject = %msg.subject,
                            error = %e,
                            "cluster: unreadable worker heartbeat skipped"
                        ),
                    },
                    None => break,
                },
                _ = tick.tick() => hub.refresh_workers(),
            }
        }
        tracing::warn!("cluster: the heartbeat subscription ended; subscribing again");
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HB: Duration = Duration::from_secs(2);

    /// A beat as a worker sends it (read from its JSON, so fields the wire adds with defaults
    /// need no change here).
    fn beat(id: &str, uptime_s: f64, running: u32, finished: u64) -> WorkerBeat {
        let json = serde_json::json!({
            "worker": id,
            "host": format!("{id}.example"),
            "parallel": 4,
            "running": running,
            "finished": finished,
            "refused": 0,
            "uptime_s": uptime_s,
        });
        WorkerBeat::from_json(json.to_string().as_bytes()).unwrap()
    }

    fn secs(s: f64) -> Duration {
        Duration::from_secs_f64(s)
    }

    #[test]
    fn a_silent_worker_turns_lost_after_three_periods_and_is_reported_once() {
        let t0 = Instant::now();
        let mut t = WorkerTable::new(HB);
        assert_eq!(t.handle_beat(beat("wa", 0.0, 1, 0), t0), BeatChange::Joined);
        assert_eq!(t.handle_beat(beat("wb", 0.0, 0, 0), t0), BeatChange::Joined);
        assert_eq!(
            t.handle_beat(beat("wb", 2.0, 2, 0), t0 + HB),
            BeatChange::Beat
        );
        // Exactly three periods of silence is still alive; a moment more is lost.
        let at = t0 + HB * 3;
        assert_eq!(t.view("wa", at).unwrap().state, WorkerState::Alive);
        assert!(t.poll_lost(at).is_empty());
        let at = at + secs(0.001);
        let wa = t.view("wa", at).unwrap();
        assert_eq!(wa.state, WorkerState::Lost);
        assert!((wa.heartbeat_age_s - 6.001).abs() < 1e-6, "{wa:?}");
        assert_eq!(
            (wa.host.as_deref(), wa.running),
            (Some("wa.example"), Some(1))
        );
        assert_eq!(t.counts(at), (1, 1));
        let lost = t.poll_lost(at);
        assert_eq!(lost.len(), 1);
        assert_eq!(lost[0].0, "wa");
        assert!(t.poll_lost(at + secs(0.5)).is_empty(), "reported once");
        assert_eq!(t.counts(t0 + HB * 10), (0, 2));
    }

    #[test]
    fn a_lost_worker_comes_back_with_its_next_beat() {
        let t0 = Instant::now();
        let mut t = WorkerTable::new(HB);
        t.handle_beat(beat("wa", 0.0, 0, 0), t0);
        let late = t0 + HB * 5;
        assert_eq!(t.poll_lost(late).len(), 1);
        assert_eq!(
            t.handle_beat(beat("wa", 10.0, 1, 3), late),
            BeatChange::Back
        );
        let v = t.view("wa", late).unwrap();
        assert_eq!(
            (v.state, v.finished, v.restarts),
            (WorkerState::Alive, Some(3), 0)
        );
        assert_eq!(v.heartbeat_age_s, 0.0);
        // It can be lost (and reported) again.
        assert_eq!(t.poll_lost(late + HB * 4).len(), 1);
    }

    #[test]
    fn a_restarted_worker_shows_its_new_counters_and_keeps_what_the_coordinator_counted() {
        let t0 = Instant::now();
        let mut t = WorkerTable::new(HB);
        t.handle_beat(beat("wa", 0.0, 0, 0), t0);
        t.handle_recorded("wa", t0 + secs(30.0));
        t.handle_recorded("wa", t0 + secs(40.0));
        t.handle_beat(beat("wa", 50.0, 1, 2), t0 + secs(50.0));
        // Killed and started again under the same id, before it was ever lost.
        let at = t0 + secs(52.0);
        assert_eq!(
            t.handle_beat(beat("wa", 0.5, 0, 0), at),
            BeatChange::Restarted
        );
        let v = t.view("wa", at).unwrap();
        assert_eq!(
            (v.finished, v.running, v.uptime_s),
            (Some(0), Some(0), Some(0.5))
        );
        assert_eq!((v.recorded, v.restarts), (2, 1));
        assert_eq!(v.state, WorkerState::Alive);
        // A restart after it was lost is a restart too (counters reset, uptime too).
        t.handle_beat(beat("wa", 10.0, 0, 4), at + secs(10.0));
        assert_eq!(
            t.handle_beat(beat("wa", 1.0, 0, 0), at + secs(60.0)),
            BeatChange::Restarted
        );
        // Counters going backwards with a longer uptime (a new process beating late) also is.
        t.handle_beat(beat("wa", 5.0, 0, 3), at + secs(64.0));
        assert_eq!(
            t.handle_beat(beat("wa", 7.0, 0, 1), at + secs(66.0)),
            BeatChange::Restarted
        );
        assert_eq!(t.view("wa", at + secs(66.0)).unwrap().restarts, 3);
    }

    #[test]
    fn throughput_counts_the_last_five_minutes_over_at_least_a_minute() {
        let t0 = Instant::now();
        let mut t = WorkerTable::new(HB);
        t.handle_beat(beat("wa", 0.0, 1, 0), t0);
        // A young worker's first result: one per minute, not one per 10 s.
        t.handle_recorded("wa", t0 + secs(10.0));
        let v = t.view("wa", t0 + secs(10.0)).unwrap();
        assert!((v.episodes_per_min - 1.0).abs() < 1e-9, "{v:?}");
        // Three more by 2 minutes: 4 over 2 minutes.
        for s in [30.0, 60.0, 110.0] {
            t.handle_recorded("wa", t0 + secs(s));
        }
        let v = t.view("wa", t0 + secs(120.0)).unwrap();
        assert!((v.episodes_per_min - 2.0).abs() < 1e-9, "{v:?}");
        // At 6 min the results at 10 s and 30 s left the window (the one at 60 s is on its
        // edge and counts): 2 over 5 minutes.
        let v = t.view("wa", t0 + secs(360.0)).unwrap();
        assert!((v.episodes_per_min - 0.4).abs() < 1e-9, "{v:?}");
        assert_eq!(v.recorded, 4);
        // An hour later only a new result is in the window; the total stays.
        t.handle_recorded("wa", t0 + secs(3600.0));
        let v = t.view("wa", t0 + secs(3600.0)).unwrap();
        assert!((v.episodes_per_min - 0.2).abs() < 1e-9, "{v:?}");
        assert_eq!(v.recorded, 5);
    }

    #[test]
    fn a_result_from_a_worker_never_heard_makes_an_entry_without_a_beat() {
        let t0 = Instant::now();
        let mut t = WorkerTable::new(HB);
        assert!(t.handle_recorded("wz", t0));
        assert!(!t.handle_recorded("", t0));
        let v = t.view("wz", t0).unwrap();
        assert_eq!((v.host, v.parallel, v.recorded), (None, None, 1));
        assert_eq!(v.state, WorkerState::Alive);
        assert_eq!(t.view("wz", t0 + HB * 4).unwrap().state, WorkerState::Lost);
        // Its first beat joins it.
        assert_eq!(
            t.handle_beat(beat("wz", 3.0, 0, 1), t0 + HB * 4),
            BeatChange::Joined
        );
        assert_eq!(t.view("wz", t0 + HB * 4).unwrap().recorded, 1);
    }

    #[test]
    fn a_full_table_replaces_the_worker_lost_the_longest_and_never_an_alive_one() {
        let t0 = Instant::now();
        let mut t = WorkerTable::new(HB);
        for i in 0..MAX_WORKERS {
            t.handle_beat(
                beat(&format!("w{i}"), 0.0, 0, 0),
                t0 + secs(i as f64 * 0.001),
            );
        }
        let now = t0 + secs(1.5);
        assert!(matches!(
            t.handle_beat(beat("late", 0.0, 0, 0), now),
            BeatChange::Ignored(_)
        ));
        assert!(!t.handle_recorded("late", now));
        // Keep all but w0 and w1 alive; w0 has been silent the longest.
        let now = t0 + HB * 4;
        for i in 2..MAX_WORKERS {
            t.handle_beat(beat(&format!("w{i}"), 8.0, 0, 0), now);
        }
        assert_eq!(
            t.handle_beat(beat("late", 0.0, 0, 0), now),
            BeatChange::Joined
        );
        assert_eq!(t.len(), MAX_WORKERS);
        assert!(t.view("w0", now).is_none() && t.view("w1", now).is_some());
        let long = "x".repeat(MAX_NAME_BYTES + 1);
        assert!(matches!(
            t.handle_beat(beat(&long, 0.0, 0, 0), now),
            BeatChange::Ignored(_)
        ));
    }

    #[test]
    fn views_serialise_with_the_documented_fields() {
        let t0 = Instant::now();
        let mut t = WorkerTable::new(HB);
        t.handle_beat(beat("wa", 1.0, 1, 0), t0);
        let v = serde_json::to_value(t.views(t0 + secs(0.5))).unwrap();
        assert_eq!(v[0]["id"], "wa");
        assert_eq!(v[0]["state"], "alive");
        assert_eq!(v[0]["parallel"], 4);
        assert_eq!(v[0]["heartbeat_age_s"], 0.5);
        assert_eq!(WorkerState::Lost.as_str(), "lost");
    }
}
