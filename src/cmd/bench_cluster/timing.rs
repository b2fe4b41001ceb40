//! The queue's timings as `scope bench cluster` reads them: a worker's `queue timing` event per
//! delivery ([`WorkerTiming`]) and the coordinator's `result timing` event per result
//! ([`CommitTiming`]), both debug events of crate `scope-cluster` in the `fmt` subscriber's
//! text (colours stripped), joined per (episode, worker, delivery) into one episode's
//! [`QueueParts`] and aggregated into an [`Overhead`]; beside them each delivery's set-up
//! outside its episode ([`setup_split`]) and a least-squares line of the object store's cost
//! against the payload's size ([`fit_line`]). All pure: no clock, no file.

use std::collections::HashMap;

/// One delivery as its worker logged it (`queue timing`, milliseconds).
#[derive(Clone, Debug, PartialEq)]
pub struct WorkerTiming {
    /// The worker's id.
    pub worker: String,
    /// The episode.
    pub episode: u32,
    /// Which delivery of the item (1 = first).
    pub delivery: u32,
    /// When the server took the item (Unix time, ms).
    pub queued_unix_ms: f64,
    /// From the worker taking a free slot (or the item's publication, if later) to the item in
    /// hand.
    pub fetch_ms: f64,
    /// The episode with its set-up on the worker.
    pub run_ms: f64,
    /// The wait after the episode for its images sent ahead, and the object-store put of a
    /// result too large for a message (with the bucket's look-up and the
    /// payload's encoding).
    pub put_ms: f64,
    /// The put and the header until the results stream acked it.
    pub publish_ms: f64,
    /// The item's ack until the server confirmed it.
    pub ack_ms: f64,
    /// The object's size.
    pub payload_bytes: u64,
    /// Transcript images sent ahead while the episode ran (0 from a worker before them).
    pub ahead_images: u64,
    /// Their bytes.
    pub ahead_bytes: u64,
    /// When the event was logged (Unix time, ms; the line's timestamp), just after the ack.
    pub logged_unix_ms: Option<f64>,
}

impl WorkerTiming {
    /// When the episode itself began (Unix time, ms), given its own wall `wall_ms`: the event's
    /// time less the ack, the publish and the episode.
    pub fn episode_start_unix_ms(&self, wall_ms: f64) -> Option<f64> {
        Some(self.logged_unix_ms? - self.ack_ms - self.publish_ms - wall_ms)
    }
}

/// One result as the coordinator logged it (`result timing`, milliseconds).
#[derive(Clone, Debug, PartialEq)]
pub struct CommitTiming {
    /// The worker that sent it.
    pub worker: String,
    /// The episode.
    pub episode: u32,
    /// Which delivery it came from.
    pub delivery: u32,
    /// From the server taking the header to the coordinator holding it.
    pub wait_ms: f64,
    /// The object-store get and decode.
    pub get_ms: f64,
    /// The daemon's checks and its store commit, until the ack is sent.
    pub commit_ms: f64,
    /// The result's ack until the server confirmed it.
    pub ack_ms: f64,
}

/// The queue's overhead of one episode (milliseconds): every part of its way through the queue
/// but the episode itself. The worker's part: its fetch (from taking a free slot, or the
/// item's publication if later, to the item in hand), the object-store put, the header until
/// the results stream's ack, the item's ack. The coordinator's part: the wait from the server
/// taking the header to the coordinator holding it (results are committed one at a time, so
/// this includes waiting behind other results), the object get, the daemon's checks and store
/// commit, the result's ack. The two parts run in two processes and overlap only by the
/// header's ack on its way back to the worker and the item's ack.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct QueueParts {
    /// Worker: free slot → item in hand.
    pub fetch: f64,
    /// Worker: the wait for the images sent ahead, and the object-store put.
    pub put: f64,
    /// Worker: header publish until the stream's ack.
    pub header: f64,
    /// Worker: item ack.
    pub item_ack: f64,
    /// Coordinator: header at the server → in hand.
    pub wait: f64,
    /// Coordinator: object get and decode.
    pub get: f64,
    /// Coordinator: checks and store commit.
    pub commit: f64,
    /// Coordinator: result ack.
    pub result_ack: f64,
}

impl QueueParts {
    /// The parts of one episode from its worker's and the coordinator's events.
    pub fn of(w: &WorkerTiming, c: &CommitTiming) -> Self {
        Self {
            fetch: w.fetch_ms,
            put: w.put_ms,
            header: (w.publish_ms - w.put_ms).max(0.0),
            item_ack: w.ack_ms,
            wait: c.wait_ms,
            get: c.get_ms,
            commit: c.commit_ms,
            result_ack: c.ack_ms,
        }
    }

    /// The parts with their names, in the order of an episode's way.
    pub fn named(&self) -> [(&'static str, f64); 8] {
        [
            ("fetch", self.fetch),
            ("images ahead + object put", self.put),
            ("header", self.header),
            ("item ack", self.item_ack),
            ("wait", self.wait),
            ("get", self.get),
            ("commit", self.commit),
            ("result ack", self.result_ack),
        ]
    }

    /// The episode's overhead: the sum of the parts.
    pub fn total(&self) -> f64 {
        self.named().iter().map(|(_, v)| v).sum()
    }
}

/// Mean, median and largest of a sample.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Spread {
    /// Mean.
    pub mean: f64,
    /// Median (the mean of the two middle values of an even sample).
    pub median: f64,
    /// Largest.
    pub max: f64,
}

impl Spread {
    /// The spread of `xs` (all zero when empty).
    pub fn of(xs: &[f64]) -> Self {
        if xs.is_empty() {
            return Self::default();
        }
        let mut v = xs.to_vec();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let median = if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        };
        Self {
            mean: v.iter().sum::<f64>() / n as f64,
            median,
            max: v[n - 1],
        }
    }
}

/// The queue's overhead over a run's episodes.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Overhead {
    /// Per-episode totals.
    pub total: Spread,
    /// Each part's mean, in [`QueueParts::named`]'s order.
    pub parts: Vec<(&'static str, f64)>,
    /// Episodes measured.
    pub episodes: usize,
}

impl Overhead {
    /// Aggregates the parts of every measured episode.
    pub fn of(parts: &[QueueParts]) -> Self {
        let totals: Vec<f64> = parts.iter().map(QueueParts::total).collect();
        let n = parts.len().max(1) as f64;
        let mut means: Vec<(&'static str, f64)> = QueueParts::default()
            .named()
            .iter()
            .map(|(k, _)| (*k, 0.0))
            .collect();
        for p in parts {
            for (slot, (_, v)) in means.iter_mut().zip(p.named()) {
                slot.1 += v / n;
            }
        }
        Self {
            total: Spread::of(&totals),
            parts: means,
            episodes: parts.len(),
        }
    }
}

/// Joins each worker event with the coordinator's event of the same (episode, worker,
/// delivery); returns the joined pairs and the worker events left without one.
pub fn join_timings(
    workers: &[WorkerTiming],
    commits: &[CommitTiming],
) -> (Vec<(WorkerTiming, QueueParts)>, usize) {
    let by: HashMap<(u32, &str, u32), &CommitTiming> = commits
        .iter()
        .map(|c| ((c.episode, c.worker.as_str(), c.delivery), c))
        .collect();
    let mut joined = Vec::new();
    let mut missing = 0;
    for w in workers {
        match by.get(&(w.episode, w.worker.as_str(), w.delivery)) {
            Some(c) => joined.push((w.clone(), QueueParts::of(w, c))),
            None => missing += 1,
        }
    }
    joined.sort_by_key(|(w, _)| (w.episode, w.delivery));
    (joined, missing)
}

/// `line` without ANSI colour sequences (`ESC [ ... letter`).
pub(super) fn strip_ansi(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// The `key=value` fields after the event message `message` in a log line of the `fmt`
/// subscriber (colours stripped); `None` when the line is not that event.
fn event_fields(line: &str, message: &str) -> Option<HashMap<String, String>> {
    let plain = strip_ansi(line);
    let rest = plain.split_once(&format!(": {message} "))?.1;
    Some(
        rest.split_whitespace()
            .filter_map(|kv| kv.split_once('='))
            .map(|(k, v)| (k.to_owned(), v.trim_matches('"').to_owned()))
            .collect(),
    )
}

fn num<T: std::str::FromStr>(f: &HashMap<String, String>, key: &str) -> Option<T> {
    f.get(key)?.parse().ok()
}

/// A worker's `queue timing` event of run `run` in `line`.
pub fn worker_timing(line: &str, run: &str) -> Option<WorkerTiming> {
    let f = event_fields(line, "queue timing")?;
    (f.get("run")? == run).then_some(())?;
    Some(WorkerTiming {
        worker: f.get("worker")?.clone(),
        episode: num(&f, "episode")?,
        delivery: num(&f, "delivery")?,
        queued_unix_ms: num(&f, "queued_unix_ms")?,
        fetch_ms: num(&f, "fetch_ms")?,
        run_ms: num(&f, "run_ms")?,
        put_ms: num(&f, "put_ms")?,
        publish_ms: num(&f, "publish_ms")?,
        ack_ms: num(&f, "ack_ms")?,
        payload_bytes: num(&f, "payload_bytes")?,
        ahead_images: num(&f, "ahead_images").unwrap_or(0),
        ahead_bytes: num(&f, "ahead_bytes").unwrap_or(0),
        logged_unix_ms: line_time_unix_ms(line),
    })
}

/// The time of a worker's VLM share grant in `line` that lets it call (the `VLM share
/// applied` debug event of `scope_cluster::endpoints` with a `max_concurrent` other than 0;
/// Unix time, ms).
pub fn grant_time(line: &str) -> Option<f64> {
    event_fields(line, "VLM share applied")?;
    if strip_ansi(line).contains("max_concurrent: 0,") {
        return None;
    }
    line_time_unix_ms(line)
}

/// The timestamp a `fmt` log line starts with (`2026-12-24T09:32:23.853525Z`, UTC), as Unix
/// time in milliseconds.
pub fn line_time_unix_ms(line: &str) -> Option<f64> {
    let plain = strip_ansi(line);
    let stamp = plain.split_whitespace().next()?.strip_suffix('Z')?;
    let (date, time) = stamp.split_once('T')?;
    let mut d = date.splitn(3, '-').map(str::parse::<i64>);
    let (y, m, day) = (d.next()?.ok()?, d.next()?.ok()?, d.next()?.ok()?);
    let mut t = time.splitn(3, ':');
    let (hh, mm) = (
        t.next()?.parse::<i64>().ok()?,
        t.next()?.parse::<i64>().ok()?,
    );
    let ss: f64 = t.next()?.parse().ok()?;
    if !(1..=12).contains(&m) || !(1..=31).contains(&day) {
        return None;
    }
    // Days from 1970-01-01 of a proleptic Gregorian date (H. Hinnant's days_from_civil).
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * (m + if m > 2 { -3 } else { 9 }) + 2) / 5 + day - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    Some(((days * 86_400 + hh * 3600 + mm * 60) as f64 + ss) * 1e3)
}

/// The coordinator's `result timing` event of run `run` in `line`.
pub fn commit_timing(line: &str, run: &str) -> Option<CommitTiming> {
    let f = event_fields(line, "result timing")?;
    (f.get("run")? == run).then_some(())?;
    Some(CommitTiming {
        worker: f.get("worker")?.clone(),
        episode: num(&f, "episode")?,
        delivery: num(&f, "delivery")?,
        wait_ms: num(&f, "wait_ms")?,
        get_ms: num(&f, "get_ms")?,
        commit_ms: num(&f, "commit_ms")?,
        ack_ms: num(&f, "ack_ms")?,
    })
}

/// Each delivery's set-up outside its episode (ms: its `run_ms` less the episode's own wall,
/// `wall_ms`), split into (first, later): each worker's first `parallel_of(worker)` deliveries
/// in the order the server took the items (they start together and wait for the worker to
/// build the run's episodes), and the rest.
pub fn setup_split(
    items: &[(WorkerTiming, f64)],
    parallel_of: impl Fn(&str) -> usize,
) -> (Vec<f64>, Vec<f64>) {
    let mut by: HashMap<&str, Vec<&(WorkerTiming, f64)>> = HashMap::new();
    for it in items {
        by.entry(it.0.worker.as_str()).or_default().push(it);
    }
    let (mut first, mut later) = (Vec::new(), Vec::new());
    let mut workers: Vec<_> = by.into_iter().collect();
    workers.sort_by(|a, b| a.0.cmp(b.0));
    for (worker, mut its) in workers {
        its.sort_by(|a, b| a.0.queued_unix_ms.total_cmp(&b.0.queued_unix_ms));
        for (i, (w, wall_ms)) in its.into_iter().enumerate() {
            let setup = w.run_ms - wall_ms;
            if i < parallel_of(worker) {
                first.push(setup);
            } else {
                later.push(setup);
            }
        }
    }
    (first, later)
}

/// For each worker with a grant in `grants` (its first VLM share grant, Unix ms): how long
/// after its first episode began the grant came (ms, 0 when it came before), from its
/// deliveries with their episodes' own wall (`items`, as for [`setup_split`]). A worker's VLM
/// calls wait for its first grant. In worker order.
pub fn grant_waits(items: &[(WorkerTiming, f64)], grants: &HashMap<String, f64>) -> Vec<f64> {
    let mut first: HashMap<&str, f64> = HashMap::new();
    for (w, wall_ms) in items {
        if let Some(t) = w.episode_start_unix_ms(*wall_ms) {
            let e = first.entry(w.worker.as_str()).or_insert(t);
            *e = e.min(t);
        }
    }
    let mut out: Vec<(&str, f64)> = first
        .into_iter()
        .filter_map(|(w, start)| Some((w, (grants.get(w)? - start).max(0.0))))
        .collect();
    out.sort_by(|a, b| a.0.cmp(b.0));
    out.into_iter().map(|(_, v)| v).collect()
}

/// The least-squares line `y = a + b·x` through `points`, as `(a, b)`; `None` with fewer than
/// two distinct `x`.
pub fn fit_line(points: &[(f64, f64)]) -> Option<(f64, f64)> {
    let n = points.len() as f64;
    if points.len() < 2 {
        return None;
    }
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    if sxx <= f64::EPSILON * n * mx.abs().max(1.0) {
        return None;
    }
    let b = sxy / sxx;
    Some((my - b * mx, b))
}

#[cfg(test)]
mod tests {
    use super::*;

    const WORKER_LINE: &str = "2026-12-25T10:00:00.123456Z DEBUG work_item{run=r-1 episode=3 delivery=1}: scope_cluster::worker: queue timing worker=bench-w2 run=r-1 episode=3 delivery=1 queued_unix_ms=1798192800123.456 fetch_ms=0.75 run_ms=5012.5 put_ms=2.25 publish_ms=2.75 ack_ms=0.25 payload_bytes=412345 ahead_images=12 ahead_bytes=345678";
    const COORD_LINE: &str = "2026-12-25T10:00:05.2Z DEBUG scope_cluster::coordinator: result timing run=r-1 episode=3 worker=bench-w2 delivery=1 wait_ms=0.5 get_ms=1.5 commit_ms=3 ack_ms=0.25";

    #[test]
    fn timing_events_are_read_from_plain_and_coloured_log_lines() {
        let w = worker_timing(WORKER_LINE, "r-1").unwrap();
        assert_eq!(
            (w.worker.as_str(), w.episode, w.delivery),
            ("bench-w2", 3, 1)
        );
        assert_eq!(w.queued_unix_ms, 1_798_192_800_123.456);
        assert_eq!((w.fetch_ms, w.put_ms, w.publish_ms), (0.75, 2.25, 2.75));
        assert_eq!(w.payload_bytes, 412_345);
        assert_eq!((w.ahead_images, w.ahead_bytes), (12, 345_678));
        // Another run's events, other events and other messages are not taken.
        assert!(worker_timing(WORKER_LINE, "r-2").is_none());
        assert!(worker_timing(COORD_LINE, "r-1").is_none());
        assert!(
            worker_timing("INFO scope_cluster::worker: worker started worker=x", "r-1").is_none()
        );
        // The fmt subscriber's colours: italics for names, dim `=`.
        let coloured = COORD_LINE
            .replace("DEBUG", "\u{1b}[34mDEBUG\u{1b}[0m")
            .replace("wait_ms=", "\u{1b}[3mwait_ms\u{1b}[0m\u{1b}[2m=\u{1b}[0m");
        let c = commit_timing(&coloured, "r-1").unwrap();
        assert_eq!(c, commit_timing(COORD_LINE, "r-1").unwrap());
        assert_eq!(
            (c.wait_ms, c.get_ms, c.commit_ms, c.ack_ms),
            (0.5, 1.5, 3.0, 0.25)
        );
        // A field missing or unreadable: not an event of ours.
        assert!(commit_timing(&COORD_LINE.replace("get_ms=1.5 ", ""), "r-1").is_none());
        assert!(commit_timing(&COORD_LINE.replace("get_ms=1.5", "get_ms=x"), "r-1").is_none());
    }

    #[test]
    fn the_overhead_is_the_sum_of_the_parts_joined_per_delivery() {
        let w = worker_timing(WORKER_LINE, "r-1").unwrap();
        let c = commit_timing(COORD_LINE, "r-1").unwrap();
        let p = QueueParts::of(&w, &c);
        // fetch 0.75 + put 2.25 + header (2.75 - 2.25) + item ack 0.25, then 0.5 + 1.5 + 3 + 0.25.
        assert_eq!(p.header, 0.5);
        assert_eq!(p.total(), 0.75 + 2.25 + 0.5 + 0.25 + 0.5 + 1.5 + 3.0 + 0.25);
        // The episode's own run time is never part of it.
        let mut slow = w.clone();
        slow.run_ms *= 10.0;
        assert_eq!(QueueParts::of(&slow, &c).total(), p.total());

        // A second delivery of episode 3 by another worker, and episode 4 whose result the
        // coordinator never logged.
        let w2 = WorkerTiming {
            worker: "bench-w1".into(),
            delivery: 2,
            fetch_ms: 1.75,
            ..w.clone()
        };
        let c2 = CommitTiming {
            worker: "bench-w1".into(),
            delivery: 2,
            commit_ms: 7.0,
            ..c.clone()
        };
        let w4 = WorkerTiming {
            episode: 4,
            ..w.clone()
        };
        let (joined, missing) =
            join_timings(&[w4, w2.clone(), w.clone()], &[c2.clone(), c.clone()]);
        assert_eq!(missing, 1);
        assert_eq!(joined.len(), 2);
        assert_eq!((joined[0].0.delivery, joined[1].0.delivery), (1, 2));
        assert_eq!(joined[1].1, QueueParts::of(&w2, &c2));

        let o = Overhead::of(&[p.clone(), QueueParts::of(&w2, &c2)]);
        assert_eq!(o.episodes, 2);
        let (t1, t2) = (p.total(), QueueParts::of(&w2, &c2).total());
        assert!((o.total.mean - (t1 + t2) / 2.0).abs() < 1e-12);
        assert_eq!(o.total.max, t2);
        assert_eq!(o.parts[0], ("fetch", (0.75 + 1.75) / 2.0));
        assert_eq!(o.parts[6], ("commit", (3.0 + 7.0) / 2.0));
        let sum_of_means: f64 = o.parts.iter().map(|(_, v)| v).sum();
        assert!((sum_of_means - o.total.mean).abs() < 1e-12);
        assert_eq!(Overhead::of(&[]).total, Spread::default());
    }

    #[test]
    fn spread_takes_the_middle_of_an_even_sample() {
        let s = Spread::of(&[4.0, 1.0, 3.0, 2.0]);
        assert_eq!((s.mean, s.median, s.max), (2.5, 2.5, 4.0));
        assert_eq!(Spread::of(&[5.0, 1.0, 3.0]).median, 3.0);
    }

    #[test]
    fn each_workers_first_items_are_its_first_wave() {
        let w = worker_timing(WORKER_LINE, "r-1").unwrap();
        let item = |worker: &str, queued: f64, run_ms: f64| WorkerTiming {
            worker: worker.into(),
            queued_unix_ms: queued,
            run_ms,
            ..w.clone()
        };
        // w1 runs 2 at once, w2 one; the episodes' own wall is 1000 ms each.
        let items = [
            (item("w1", 3.0, 1010.0), 1000.0),
            (item("w2", 2.0, 1900.0), 1000.0),
            (item("w1", 1.0, 1800.0), 1000.0),
            (item("w1", 0.0, 1850.0), 1000.0),
            (item("w2", 4.0, 1020.0), 1000.0),
        ];
        let (first, later) = setup_split(&items, |w| if w == "w1" { 2 } else { 1 });
        assert_eq!(first, [850.0, 800.0, 900.0]);
        assert_eq!(later, [10.0, 20.0]);
    }

    #[test]
    fn only_a_grant_that_lets_a_worker_call_counts() {
        let line = |n: u32| {
            format!(
                "2026-12-24T09:36:17.821612Z DEBUG scope_cluster::endpoints: VLM share applied \
                 endpoint=d42398 epoch=7 share=LimitShare {{ max_concurrent: {n}, \
                 requests_per_minute: 0, tokens_per_minute: 0 }}"
            )
        };
        assert!(grant_time(&line(0)).is_none());
        assert!((grant_time(&line(21)).unwrap() - 1_798_104_977_821.612).abs() < 1e-3);
        assert!(grant_time(WORKER_LINE).is_none());
    }

    #[test]
    fn log_timestamps_are_unix_milliseconds() {
        let close = |line: &str, want: f64| {
            let got = line_time_unix_ms(line).unwrap();
            assert!((got - want).abs() < 1e-3, "{line}: {got} != {want}");
        };
        close(WORKER_LINE, 1_798_192_800_123.456);
        close("2024-02-29T23:59:59.5Z  INFO x: y", 1_709_251_199_500.0);
        close("\u{1b}[2m1970-01-01T00:00:00Z\u{1b}[0m DEBUG x: y", 0.0);
        assert!(line_time_unix_ms("2026-13-01T00:00:00Z x").is_none());
        assert!(line_time_unix_ms("no time here").is_none());
    }

    #[test]
    fn a_workers_grant_wait_runs_from_its_first_episode() {
        let w = worker_timing(WORKER_LINE, "r-1").unwrap();
        let logged = w.logged_unix_ms.unwrap();
        // The event comes 0.25 ms (ack) + 2.75 ms (publish) after the episode's end.
        assert!((w.episode_start_unix_ms(1000.0).unwrap() - (logged - 1003.0)).abs() < 1e-6);
        let later = WorkerTiming {
            logged_unix_ms: Some(logged + 5000.0),
            ..w.clone()
        };
        let other = WorkerTiming {
            worker: "bench-w9".into(),
            ..w.clone()
        };
        let items = [(later, 1000.0), (w.clone(), 1000.0), (other, 1000.0)];
        let start = logged - 1003.0;
        let grants = HashMap::from([
            ("bench-w2".to_owned(), start + 2000.0),
            ("bench-w3".to_owned(), start),
        ]);
        // bench-w9 has no grant, bench-w3 no deliveries: only bench-w2, from its first episode.
        assert_eq!(grant_waits(&items, &grants), [2000.0]);
        let early = HashMap::from([("bench-w2".to_owned(), start - 10.0)]);
        assert_eq!(grant_waits(&items, &early), [0.0]);
    }

    #[test]
    fn the_line_fit_recovers_a_line_and_refuses_a_point() {
        let pts: Vec<(f64, f64)> = (0..5)
            .map(|i| (f64::from(i), 2.0 + 3.0 * f64::from(i)))
            .collect();
        let (a, b) = fit_line(&pts).unwrap();
        assert!(
            (a - 2.0).abs() < 1e-12 && (b - 3.0).abs() < 1e-12,
            "{a} {b}"
        );
        assert!(fit_line(&pts[..1]).is_none());
        assert!(fit_line(&[(1.0, 2.0), (1.0, 3.0)]).is_none());
    }
}
