//! Live maps of a worker's episodes for the coordinator's dashboard (issue 17: "live maps of
//! remote episodes still show"). A [`RemoteLive`] is the progress sink of one episode on a
//! worker: on [`ProgressEvent::Map`] it lets at most one map through per
//! `cluster.live_map_interval_s` ([`MapGate`]), renders it as a PNG on the blocking pool
//! ([`LiveMap::render_png`] at the run's `daemon.map_px_per_cell`) and publishes it as a
//! [`LiveFrame`] on core NATS subject `P.live.<run>.<index>` ([`crate::Names::live`]). Nothing
//! is kept or retried: a map lost on the way is replaced by the next one.
//!
//! The driver calls the sink from its own task after every step, so the call only takes the
//! gate's lock and, when the gate admits the map, spawns the task that renders and sends it. A
//! map that comes while the one before is still rendering or being sent is dropped, not
//! queued: a worker whose CPU is short sends fewer maps rather than growing a backlog.
//! Other progress events are not forwarded (the coordinator counts an episode when its record
//! is committed).

use crate::link::{Link, Names};
use crate::wire::{LiveFrame, LiveHeader};
use scope_runtime::driver::{NoProgress, Progress, ProgressEvent};
use scope_runtime::live::LiveMap;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Which maps of one episode go: at most one per interval, and none while the one before is
/// in flight (rendering or being sent). Sans-IO: the caller passes the time.
#[derive(Clone, Debug)]
pub struct MapGate {
    interval: Duration,
    last: Option<Instant>,
    in_flight: bool,
}

impl MapGate {
    /// A gate letting one map through per `interval`.
    pub fn new(interval: Duration) -> Self {
        Self {
            interval,
            last: None,
            in_flight: false,
        }
    }

    /// A map came at `now`: whether it goes. It does when none is in flight and none went in
    /// the `interval` before `now`; it is then in flight until [`MapGate::handle_sent`].
    pub fn handle_map(&mut self, now: Instant) -> bool {
        if self.in_flight {
            return false;
        }
        if let Some(last) = self.last
            && now.saturating_duration_since(last) < self.interval
        {
            return false;
        }
        self.last = Some(now);
        self.in_flight = true;
        true
    }

    /// The map in flight was sent, or given up.
    pub fn handle_sent(&mut self) {
        self.in_flight = false;
    }

    /// Whether a map is in flight.
    pub fn in_flight(&self) -> bool {
        self.in_flight
    }
}

/// The progress sink of one episode of a run on a worker: forwards its live maps (see the
/// module doc).
#[derive(Debug)]
pub struct RemoteLive {
    client: async_nats::Client,
    names: Names,
    run: String,
    worker: String,
    px_per_cell: u32,
    gate: Arc<Mutex<MapGate>>,
    rt: tokio::runtime::Handle,
}

impl RemoteLive {
    /// The sink of one episode of `run` on `worker`, drawing maps at `px_per_cell`; a sink that
    /// ignores everything when `cluster.live_map_interval_s` is 0 or when called outside a
    /// tokio runtime (the maps are rendered and sent on the current one).
    pub fn sink(link: &Link, run: &str, worker: &str, px_per_cell: u32) -> Arc<dyn Progress> {
        let interval = link.cfg.live_map_interval_s;
        let Ok(rt) = tokio::runtime::Handle::try_current() else {
            tracing::debug!("no async runtime: live maps are not sent");
            return Arc::new(NoProgress);
        };
        if interval <= 0.0 || !interval.is_finite() {
            return Arc::new(NoProgress);
        }
        Arc::new(Self {
            client: link.client.clone(),
            names: link.names.clone(),
            run: run.to_owned(),
            worker: worker.to_owned(),
            px_per_cell,
            gate: Arc::new(Mutex::new(MapGate::new(Duration::from_secs_f64(interval)))),
            rt,
        })
    }

    fn send(&self, map: Arc<LiveMap>) {
        let sent = Sent(self.gate.clone());
        let client = self.client.clone();
        let subject = self.names.live(&self.run, map.episode);
        let (run, worker, px) = (self.run.clone(), self.worker.clone(), self.px_per_cell);
        self.rt.spawn(async move {
            // The gate opens again however this task ends.
            let _sent = sent;
            let (episode, step) = (map.episode, map.step);
            let rendered = tokio::task::spawn_blocking(move || {
                let png = map.render_png(px).map_err(|e| e.to_string())?;
                let header = LiveHeader::of(&run, &worker, &map);
                Ok::<_, String>(LiveFrame { header, png }.encode())
            })
            .await;
            let payload = match rendered {
                Ok(Ok(p)) => p,
                Ok(Err(e)) => {
                    tracing::debug!(episode, step, error = %e, "live map not rendered");
                    return;
                }
                Err(e) => {
                    tracing::debug!(episode, step, error = %e, "live map rendering panicked");
                    return;
                }
            };
            if payload.len() > client.max_payload() {
                tracing::debug!(
                    episode,
                    step,
                    bytes = payload.len(),
                    max_payload = client.max_payload(),
                    "live map larger than the server takes; not sent"
                );
                return;
            }
            if let Err(e) = client.publish(subject, payload.into()).await {
                tracing::debug!(episode, step, error = %e, "live map not sent");
            }
        });
    }
}

impl Progress for RemoteLive {
    fn event(&self, event: ProgressEvent<'_>) {
        let ProgressEvent::Map(map) = event else {
            return;
        };
        if lock(&self.gate).handle_map(Instant::now()) {
            self.send(map);
        }
    }
}

fn lock(gate: &Mutex<MapGate>) -> MutexGuard<'_, MapGate> {
    gate.lock().unwrap_or_else(|e| e.into_inner())
}

/// Opens the gate when dropped: the map in flight is sent or given up.
struct Sent(Arc<Mutex<MapGate>>);

impl Drop for Sent {
    fn drop(&mut self) {
        lock(&self.0).handle_sent();
    }
}

#[cfg(test)]
mod tests {
    use super::MapGate;
    use std::time::{Duration, Instant};

    #[test]
    fn one_map_per_interval_and_none_while_one_is_in_flight() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let mut g = MapGate::new(Duration::from_millis(1000));
        assert!(g.handle_map(at(0)), "the first map goes");
        assert!(g.in_flight());
        // Still rendering: dropped, however long it takes.
        assert!(!g.handle_map(at(1500)));
        g.handle_sent();
        // The interval runs from the last map that went, not from the dropped one.
        assert!(g.handle_map(at(1600)));
        g.handle_sent();
        assert!(!g.handle_map(at(2000)) && !g.handle_map(at(2599)));
        assert!(
            !g.in_flight(),
            "a map held back by the interval is not in flight"
        );
        assert!(g.handle_map(at(2600)));
        g.handle_sent();
        // Steps every 100 ms for 10 s: one map a second goes.
        let sent = (27..127)
            .filter(|i| {
                let ok = g.handle_map(at(i * 100));
                g.handle_sent();
                ok
            })
            .count();
        assert_eq!(sent, 10);
    }

    #[test]
    fn a_clock_going_back_does_not_open_the_gate() {
        let t0 = Instant::now() + Duration::from_secs(10);
        let mut g = MapGate::new(Duration::from_secs(1));
        assert!(g.handle_map(t0));
        g.handle_sent();
        assert!(!g.handle_map(t0 - Duration::from_secs(5)));
    }
}
