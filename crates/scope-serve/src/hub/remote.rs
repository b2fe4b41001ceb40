//! Live maps of the episodes that run on the cluster's workers (`scope serve --cluster`): each
//! worker publishes a running episode's map, already rendered, at most every
//! `cluster.live_map_interval_s` ([`scope_cluster::remote_live`]); [`follow_live_maps`] feeds
//! them to the hub, which keeps them in a [`RemoteMaps`] table beside the maps of local
//! episodes, so `/api/live`, the episode's `map.png` and the dashboard show them alike.
//!
//! What the network can make the table hold is bounded: only maps of runs running here and of
//! episodes not yet recorded are kept (a late map of a committed episode is dropped), one per
//! episode, a PNG of at most [`scope_cluster::wire::MAX_LIVE_PNG_BYTES`], at most
//! [`MAX_REMOTE_MAPS`] maps and [`MAX_REMOTE_MAP_BYTES`] of PNG (the least recently updated
//! go first), and a map not updated for [`REMOTE_MAP_TTL`] goes (its worker died mid-episode;
//! the redelivered episode sends new ones). An entry leaves when its episode's record is
//! committed and every entry of a run when the run stops. The table is pure: the caller
//! passes the time.

use super::{Hub, LiveView, map_url};
use futures_util::StreamExt as _;
use scope_cluster::LiveFrame;
use scope_cluster::coordinator::Coordinator;
use scope_cluster::wire::{LiveHeader, MAX_LIVE_PNG_BYTES};
use scope_runtime::live::LiveFrontier;
use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A remote map not updated for this long is dropped: its worker died or lost the episode (a
/// step slower than this shows no map until its next one).
pub const REMOTE_MAP_TTL: Duration = Duration::from_secs(120);
/// Remote maps kept at most (one per running episode).
pub const MAX_REMOTE_MAPS: usize = 256;
/// Bytes of remote PNGs kept at most.
pub const MAX_REMOTE_MAP_BYTES: usize = 64 * 1024 * 1024;

/// The latest map of one remote episode.
#[derive(Debug)]
pub(super) struct RemoteMap {
    header: LiveHeader,
    png: Arc<Vec<u8>>,
    received: Instant,
}

impl RemoteMap {
    /// The map's PNG.
    pub(super) fn png(&self) -> Arc<Vec<u8>> {
        self.png.clone()
    }

    /// The map as the API lists it (the same fields and `map_url` as a local one).
    pub(super) fn view(&self) -> LiveView {
        let h = &self.header;
        LiveView {
            run: h.run.clone(),
            episode: h.episode,
            step: h.step,
            subtask: h.subtask,
            goal: h.goal.clone(),
            agent: h.agent,
            frontiers: h
                .frontiers
                .iter()
                .map(|f| LiveFrontier {
                    id: f.id,
                    centroid: f.centroid,
                    value: f.value,
                })
                .collect(),
            map_url: map_url(&h.run, h.episode, h.step),
        }
    }
}

/// What became of a remote map.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Taken {
    /// It is the episode's map now.
    Kept,
    /// It was dropped: why.
    Ignored(&'static str),
}

/// The remote maps and the runs they may belong to.
#[derive(Debug, Default)]
pub(super) struct RemoteMaps {
    /// Runs running here, with their episodes recorded since they started.
    runs: BTreeMap<String, BTreeSet<u32>>,
    maps: BTreeMap<(String, u32), RemoteMap>,
    /// PNG bytes of `maps`.
    bytes: usize,
}

impl RemoteMaps {
    /// `run` is running: its maps are taken from now on.
    pub(super) fn handle_run_running(&mut self, run: &str) {
        self.runs.entry(run.to_owned()).or_default();
    }

    /// `run` stopped (finished, failed, cancelled, interrupted): its maps go, and later ones
    /// are dropped.
    pub(super) fn handle_run_stopped(&mut self, run: &str) {
        self.runs.remove(run);
        self.remove_where(|(r, _), _| r == run);
    }

    /// Episode `episode` of `run` was recorded: its map goes, and later ones are dropped.
    pub(super) fn handle_recorded(&mut self, run: &str, episode: u32) {
        if let Some(done) = self.runs.get_mut(run) {
            done.insert(episode);
        }
        if let Some(m) = self.maps.remove(&(run.to_owned(), episode)) {
            self.bytes -= m.png.len();
        }
    }

    /// A map came at `now`.
    pub(super) fn handle_map(&mut self, frame: LiveFrame, now: Instant) -> Taken {
        self.poll_stale(now);
        let h = &frame.header;
        let Some(done) = self.runs.get(&h.run) else {
            return Taken::Ignored("its run is not running here");
        };
        if done.contains(&h.episode) {
            return Taken::Ignored("its episode is recorded");
        }
        if frame.png.len() > MAX_LIVE_PNG_BYTES {
            return Taken::Ignored("its PNG is too large");
        }
        let key = (h.run.clone(), h.episode);
        let png = Arc::new(frame.png);
        self.bytes += png.len();
        let map = RemoteMap {
            header: frame.header,
            png,
            received: now,
        };
        if let Some(old) = self.maps.insert(key, map) {
            self.bytes -= old.png.len();
        }
        while self.maps.len() > MAX_REMOTE_MAPS || self.bytes > MAX_REMOTE_MAP_BYTES {
            let oldest = self
                .maps
                .iter()
                .min_by_key(|(_, m)| m.received)
                .map(|(k, _)| k.clone());
            let Some(k) = oldest else { break };
            if let Some(m) = self.maps.remove(&k) {
                self.bytes -= m.png.len();
            }
        }
        Taken::Kept
    }

    /// Drops the maps not updated for [`REMOTE_MAP_TTL`] before `now`; returns how many.
    pub(super) fn poll_stale(&mut self, now: Instant) -> usize {
        let before = self.maps.len();
        self.remove_where(|_, m| now.saturating_duration_since(m.received) > REMOTE_MAP_TTL);
        before - self.maps.len()
    }

    /// The map of one episode.
    pub(super) fn get(&self, run: &str, episode: u32) -> Option<&RemoteMap> {
        self.maps.get(&(run.to_owned(), episode))
    }

    /// Every map, by run and episode.
    pub(super) fn maps(&self) -> impl Iterator<Item = &RemoteMap> {
        self.maps.values()
    }

    fn remove_where(&mut self, mut gone: impl FnMut(&(String, u32), &RemoteMap) -> bool) {
        let bytes = &mut self.bytes;
        self.maps.retain(|k, m| {
            let g = gone(k, m);
            if g {
                *bytes -= m.png.len();
            }
            !g
        });
    }
}

/// Starts keeping the workers' live maps in `hub` and returns the task that feeds them from the
/// coordinator's subscription until the process ends (an unreadable map is logged at debug and
/// skipped; a lost subscription is made again). The table is on when this returns, before the
/// task first runs, so no run that starts later has its maps dropped.
pub(crate) fn follow_live_maps(
    coord: Coordinator,
    hub: Arc<Hub>,
) -> impl std::future::Future<Output = ()> {
    hub.watch_remote_maps();
    async move {
        loop {
            let mut maps = match coord.live_maps().await {
                Ok(s) => s,
                Err(e) => {
                    tracing::warn!(error = %e, "cluster: cannot follow live maps; retrying");
                    tokio::time::sleep(Duration::from_secs(2)).await;
                    continue;
                }
            };
            while let Some(msg) = maps.next().await {
                match coord.live_frame(&msg) {
                    Ok(frame) => hub.remote_map(frame),
                    Err(e) => tracing::debug!(
                        subject = %msg.subject,
                        error = %e,
                        "cluster: unreadable live map skipped"
                    ),
                }
            }
            tracing::warn!("cluster: the live map subscription ended; subscribing again");
            tokio::time::sleep(Duration::from_secs(1)).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use scope_cluster::wire::LiveMapFrontier;

    fn frame(run: &str, episode: u32, step: u32, png_bytes: usize) -> LiveFrame {
        let mut png = vec![0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];
        png.resize(png_bytes.max(8), 7);
        LiveFrame {
            header: LiveHeader {
                run: run.into(),
                episode,
                step,
                subtask: 0,
                goal: "chair".into(),
                agent: [1.0, 0.0, 2.0],
                frontiers: vec![LiveMapFrontier {
                    id: 3,
                    centroid: [0.5, 0.0, 0.5],
                    value: 0.25,
                }],
                worker: "w1".into(),
            },
            png,
        }
    }

    #[test]
    fn maps_are_kept_only_for_running_runs_and_unrecorded_episodes() {
        let t0 = Instant::now();
        let mut t = RemoteMaps::default();
        assert_eq!(
            t.handle_map(frame("r1", 0, 1, 100), t0),
            Taken::Ignored("its run is not running here")
        );
        t.handle_run_running("r1");
        assert_eq!(t.handle_map(frame("r1", 0, 1, 100), t0), Taken::Kept);
        assert_eq!(t.handle_map(frame("r1", 1, 4, 50), t0), Taken::Kept);
        // The latest map of an episode replaces the one before (a redelivery starts at 0).
        assert_eq!(t.handle_map(frame("r1", 0, 0, 60), t0), Taken::Kept);
        let v = t.get("r1", 0).unwrap().view();
        assert_eq!((v.step, v.frontiers[0].id), (0, 3));
        assert_eq!(v.map_url, "/api/runs/r1/episodes/0/map.png?step=0");
        assert_eq!(t.bytes, 110);
        // Recorded: the map goes and a late one is dropped.
        t.handle_recorded("r1", 0);
        assert!(t.get("r1", 0).is_none());
        assert_eq!(
            t.handle_map(frame("r1", 0, 9, 100), t0),
            Taken::Ignored("its episode is recorded")
        );
        assert_eq!(t.bytes, 50);
        // The run stops: all its maps go, later ones are dropped.
        t.handle_run_stopped("r1");
        assert_eq!(t.maps().count(), 0);
        assert_eq!(t.bytes, 0);
        assert!(matches!(
            t.handle_map(frame("r1", 1, 5, 10), t0),
            Taken::Ignored(_)
        ));
    }

    #[test]
    fn the_hub_serves_remote_maps_like_local_ones_while_their_episode_runs() {
        let hub = Hub::new(16, 4, 2);
        hub.run_status("r1", "running", None);
        hub.remote_map(frame("r1", 2, 7, 40));
        assert!(hub.live_views().is_empty(), "kept without a cluster");
        hub.watch_remote_maps();
        hub.run_status("r1", "running", None);
        hub.remote_map(frame("r1", 2, 7, 40));
        hub.remote_map(frame("r2", 0, 1, 40)); // not running here
        let views = hub.live_views();
        assert_eq!(views.len(), 1, "{views:?}");
        let v = &views[0];
        assert_eq!((v.run.as_str(), v.episode, v.step), ("r1", 2, 7));
        assert_eq!(v.map_url, "/api/runs/r1/episodes/2/map.png?step=7");
        assert_eq!((v.goal.as_str(), v.agent), ("chair", [1.0, 0.0, 2.0]));
        assert_eq!(hub.live_view("r1", 2).unwrap().step, 7);
        let png = hub.live_png("r1", 2).unwrap().unwrap();
        assert_eq!((png.len(), &png[1..4]), (40, &b"PNG"[..]));
        assert!(hub.live_png("r1", 3).unwrap().is_none());
        // Its record is committed: the map goes and a late one stays out.
        let rec = scope_runtime::record::EpisodeRecord {
            index: 2,
            id: "gen-2/ep-0".into(),
            scene: "gen-2".into(),
            benchmark: scope_runtime::spec::Benchmark::Goat,
            status: scope_runtime::record::EpisodeStatus::Finished,
            subtasks: Vec::new(),
            steps: 8,
            wall_s: 1.0,
            map_bytes: 0,
            exchanges: Vec::new(),
            views: Vec::new(),
            images: Vec::new(),
        };
        hub.episode_recorded("r1", &rec);
        hub.remote_map(frame("r1", 2, 8, 40));
        assert!(hub.live_view("r1", 2).is_none() && hub.live_png("r1", 2).unwrap().is_none());
        // The run ends: every map of it goes.
        hub.remote_map(frame("r1", 3, 1, 40));
        assert_eq!(hub.live_views().len(), 1);
        hub.run_status("r1", "finished", None);
        assert!(hub.live_views().is_empty());
    }

    #[test]
    fn a_silent_episode_goes_after_the_ttl() {
        let t0 = Instant::now();
        let mut t = RemoteMaps::default();
        t.handle_run_running("r1");
        t.handle_map(frame("r1", 0, 1, 10), t0);
        t.handle_map(frame("r1", 1, 1, 10), t0 + Duration::from_secs(60));
        assert_eq!(t.poll_stale(t0 + REMOTE_MAP_TTL), 0);
        assert_eq!(
            t.poll_stale(t0 + REMOTE_MAP_TTL + Duration::from_secs(1)),
            1
        );
        assert!(t.get("r1", 0).is_none() && t.get("r1", 1).is_some());
        // A new map of the episode brings it back (its redelivery runs elsewhere).
        let later = t0 + REMOTE_MAP_TTL + Duration::from_secs(2);
        assert_eq!(t.handle_map(frame("r1", 0, 0, 10), later), Taken::Kept);
        assert_eq!(t.bytes, 20);
    }

    #[test]
    fn the_table_holds_at_most_its_bounds_and_drops_the_least_recent_first() {
        let t0 = Instant::now();
        let mut t = RemoteMaps::default();
        t.handle_run_running("r1");
        let n = MAX_REMOTE_MAPS as u32 + 10;
        for i in 0..n {
            let at = t0 + Duration::from_millis(u64::from(i));
            assert_eq!(t.handle_map(frame("r1", i, 1, 16), at), Taken::Kept);
        }
        assert_eq!(t.maps().count(), MAX_REMOTE_MAPS);
        assert!(t.get("r1", 9).is_none() && t.get("r1", 10).is_some());
        assert!(t.get("r1", n - 1).is_some());
        // Too large a PNG is never kept; large ones evict by bytes.
        assert_eq!(
            t.handle_map(frame("r1", 0, 1, MAX_LIVE_PNG_BYTES + 1), t0),
            Taken::Ignored("its PNG is too large")
        );
        let big = MAX_LIVE_PNG_BYTES;
        for i in 0..40 {
            let at = t0 + Duration::from_secs(1) + Duration::from_millis(i);
            t.handle_map(frame("r1", 1000 + i as u32, 1, big), at);
        }
        assert!(t.bytes <= MAX_REMOTE_MAP_BYTES, "{} bytes", t.bytes);
        let sum: usize = t.maps().map(|m| m.png.len()).sum();
        assert_eq!(sum, t.bytes);
        assert!(t.get("r1", 1039).is_some() && t.get("r1", 1000).is_none());
    }
}
