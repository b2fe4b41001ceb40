//! A soak of `scope serve` on loopback: 110 small runs submitted in concurrent bursts, random
//! cancels and resumes, and 6 SIGKILLs of the daemon at random moments, each followed by a restart
//! on the same store (the restarted daemon resumes the queued and running runs by itself; the test
//! resumes the cancelled ones). At the end every planned episode of every run is recorded exactly
//! once (by run id and episode index, read from the store), the store passes SQLite's integrity
//! check, the last daemon's resident memory after the soak is within 1.5× of what it was after its
//! first 10 finished runs, and the last daemon, stopped with SIGTERM, leaves no iceoryx2 files.
//!
//! Bounded: a fixed seed, fixed counts, tiny runs (64² views, 4 steps per subtask, 1–2 subtasks
//! per episode, small houses, latencies × 0.0002), and a time limit on every wait.
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

mod support;

use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;
use support::*;

/// Runs submitted while the daemon is being killed and restarted.
const CHAOS_RUNS: usize = 60;
/// Runs submitted to the last daemon process, after its first RSS sample.
const STEADY_RUNS: usize = 50;
/// SIGKILLs of the daemon (each followed by a restart on the same store).
const KILLS: usize = 6;
/// Threads submitting at once in a burst.
const SUBMITTERS: usize = 5;
/// `daemon.max_running_runs` of the soak.
const MAX_RUNNING: usize = 3;
/// Runs submitted to the last daemon process and finished (with any it resumed) before its first
/// RSS sample.
const WARM_RUNS: usize = 10;

/// The daemon's settings: tiny runs, several at once.
fn soak_args() -> Vec<String> {
    [
        "agent.image_width=64",
        "agent.image_height=64",
        "map.frontier.snapshot_size_px=64",
        "vlm.surrogate.time_scale=0.0002",
        "runtime.step_budget_min=4",
        "runtime.step_budget_area_factor=0.0",
        "runtime.parallel_episodes=2",
        "episodes.goat_min_subtasks=1",
        "episodes.goat_max_subtasks=2",
        "episodes.view_point_candidates=8",
        "episodes.image_goals_per_instance=1",
        "scene.min_rooms=2",
        "scene.max_rooms=4",
        "scene.min_area_m2=30",
        "scene.max_area_m2=60",
        "daemon.drain_timeout_s=60",
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .chain([format!("daemon.max_running_runs={MAX_RUNNING}")])
    .flat_map(|s| ["--set".to_owned(), s])
    .collect()
}

#[derive(Default)]
struct Counts {
    cancels: usize,
    resumes: usize,
    kills: usize,
}

/// Submits `n` runs from [`SUBMITTERS`] threads at once; returns (run id, planned episodes).
fn burst(addr: &str, n: usize, rng: &mut Rng) -> Vec<(String, u32)> {
    let bodies: Vec<(String, u32)> = (0..n)
        .map(|_| {
            let episodes = 1 + rng.below(2) as u32;
            let body = format!(
                r#"{{"episodes":{episodes},"seed":{},"parallel":{}}}"#,
                rng.below(40),
                1 + rng.below(2)
            );
            (body, episodes)
        })
        .collect();
    let mut out = Vec::new();
    std::thread::scope(|s| {
        let handles: Vec<_> = bodies
            .chunks(n.div_ceil(SUBMITTERS))
            .map(|part| {
                s.spawn(move || {
                    part.iter()
                        .map(|(body, eps)| {
                            let ids = submit(addr, body);
                            assert_eq!(ids.len(), 1);
                            (ids[0].clone(), *eps)
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for h in handles {
            out.extend(h.join().unwrap());
        }
    });
    out
}

/// Cancels a few random runs and resumes a few cancelled ones (errors such as 409 for a run that
/// finished meanwhile are fine: only accepted requests are counted).
fn shuffle_controls(addr: &str, runs: &[(String, u32)], rng: &mut Rng, c: &mut Counts) {
    for _ in 0..1 + rng.below(3) {
        let (id, _) = &runs[rng.below(runs.len())];
        let (s, v) = json(addr, "POST", &format!("/api/runs/{id}/cancel"), None);
        assert!(s == 202 || s == 409, "cancel {id}: {s} {v}");
        if s == 202 {
            c.cancels += 1;
        }
    }
    let cancelled = runs_with_status(addr, "cancelled");
    for id in cancelled.iter().filter(|_| rng.chance(0.5)) {
        c.resumes += resume(addr, id) as usize;
    }
}

/// Resumes run `id`; whether the daemon accepted it (a run still stopping answers 409).
fn resume(addr: &str, id: &str) -> bool {
    let (s, v) = json(addr, "POST", &format!("/api/runs/{id}/resume"), None);
    assert!(s == 202 || s == 409, "resume {id}: {s} {v}");
    s == 202
}

/// Every run's status, as `GET /api/runs` lists them.
fn statuses(addr: &str) -> BTreeMap<String, String> {
    let (s, v) = json(addr, "GET", "/api/runs", None);
    assert_eq!(s, 200, "{v}");
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            (
                r["run_id"].as_str().unwrap().to_owned(),
                r["status"].as_str().unwrap().to_owned(),
            )
        })
        .collect()
}

fn runs_with_status(addr: &str, status: &str) -> Vec<String> {
    statuses(addr)
        .into_iter()
        .filter(|(_, s)| s == status)
        .map(|(id, _)| id)
        .collect()
}

/// The files iceoryx2 left of a daemon process (all its runs' prefixes `scoped_<pid>_<n>`), their
/// apparent size and the memory they hold (allocated blocks; /dev/shm is memory).
fn leftovers(pid: i32) -> (Vec<String>, u64, u64) {
    use std::os::unix::fs::MetadataExt as _;
    let files = shm_files(pid);
    let metas: Vec<_> = files
        .iter()
        .filter_map(|f| std::fs::metadata(f).ok())
        .filter(|m| m.is_file())
        .collect();
    let apparent = metas.iter().map(|m| m.len()).sum();
    let held = metas.iter().map(|m| m.blocks() * 512).sum();
    (files, apparent, held)
}

#[test]
fn killed_cancelled_and_resumed_runs_record_every_episode_exactly_once() {
    let dir = tempfile::tempdir().unwrap();
    let args = soak_args();
    // Two generators: the runs' plans are the same on every execution; the chaos (cancels,
    // resumes, kill moments) draws as often as the timing lets it.
    let (mut plans, mut rng) = (Rng::new(0x50a4), Rng::new(0xc4a0));
    let mut counts = Counts::default();
    let mut runs: Vec<(String, u32)> = Vec::new();
    let mut killed_pids = Vec::new();

    // Chaos: bursts of submissions, cancels and resumes, and a SIGKILL at a random moment of
    // each round; the daemon restarts on the same store and resumes what was queued or running.
    let mut d = Daemon::start(dir.path(), &args, &[]);
    for round in 0..KILLS {
        runs.extend(burst(&d.addr, CHAOS_RUNS / KILLS, &mut plans));
        // A random moment once something runs (generating a run's houses comes first).
        wait_for(Duration::from_secs(120), "a running run", || {
            statuses(&d.addr).values().any(|s| s == "running")
        });
        let until = std::time::Instant::now() + Duration::from_millis(rng.below(3000) as u64);
        while std::time::Instant::now() < until {
            shuffle_controls(&d.addr, &runs, &mut rng, &mut counts);
            std::thread::sleep(Duration::from_millis(100 + rng.below(600) as u64));
        }
        let before = statuses(&d.addr);
        let running = before.values().filter(|s| *s == "running").count();
        d.signal("-KILL");
        d.wait(Duration::from_secs(30));
        counts.kills += 1;
        killed_pids.push(d.pid());
        println!(
            "soak: kill {} of pid {} with {running} run(s) running, {} submitted",
            round + 1,
            d.pid(),
            runs.len()
        );
        d = Daemon::start(dir.path(), &args, &[]);
    }

    // The last daemon process: every RSS sample below is of this process (the last restart
    // happened above, before the first sample). Runs the killed daemons left are resumed here.
    let pid = d.pid();
    let finished_at_start: BTreeSet<String> =
        runs_with_status(&d.addr, "finished").into_iter().collect();
    // The chaos may leave fewer than WARM_RUNS runs to resume (all finished or cancelled, the
    // more so the faster episodes run), so the last daemon gets WARM_RUNS runs of its own to
    // finish before its first RSS sample.
    runs.extend(burst(&d.addr, WARM_RUNS, &mut plans));
    wait_for(
        Duration::from_secs(300),
        "the last daemon's first finished runs",
        || {
            let now = runs_with_status(&d.addr, "finished");
            now.iter()
                .filter(|r| !finished_at_start.contains(*r))
                .count()
                >= WARM_RUNS
        },
    );
    let rss_warm = rss_kb(pid);

    // Steady: the rest of the runs, with cancels and resumes, then resume whatever stays cancelled
    // until every run has finished.
    runs.extend(burst(&d.addr, STEADY_RUNS, &mut plans));
    let mut last_shuffle = std::time::Instant::now();
    wait_for(Duration::from_secs(900), "every run to finish", || {
        let st = statuses(&d.addr);
        let open = runs
            .iter()
            .filter(|(id, _)| st.get(id).map(String::as_str) != Some("finished"))
            .count();
        if open > 0 && counts.cancels < 40 && last_shuffle.elapsed() > Duration::from_secs(2) {
            shuffle_controls(&d.addr, &runs, &mut rng, &mut counts);
            last_shuffle = std::time::Instant::now();
        }
        for (id, s) in &st {
            assert_ne!(
                s,
                "failed",
                "run {id} failed: {}",
                run_of(&d.addr, id)["run"]
            );
            if s == "cancelled" {
                counts.resumes += resume(&d.addr, id) as usize;
            }
        }
        open == 0
    });
    // Idle now; let the last run's teardown settle before sampling.
    std::thread::sleep(Duration::from_secs(1));
    let rss_end = rss_kb(pid);

    d.signal("-TERM");
    let st = d.wait(Duration::from_secs(120));
    assert!(st.success(), "SIGTERM exit: {st:?}");

    // Every planned episode exactly once, from the store.
    let store = scope_eval::store::Store::open(dir.path().join("daemon.db")).unwrap();
    assert!(store.integrity_check().unwrap());
    let (mut recorded_total, mut lost, mut duplicated, mut failed_eps) = (0, 0, 0, 0);
    let mut problems = Vec::new();
    for (id, planned) in &runs {
        let eps = store.episodes(id).unwrap();
        let got: Vec<u32> = eps.iter().map(|e| e.index).collect();
        let distinct: BTreeSet<u32> = got.iter().copied().collect();
        recorded_total += got.len();
        duplicated += got.len() - distinct.len();
        lost += (0..*planned).filter(|i| !distinct.contains(i)).count();
        failed_eps += eps
            .iter()
            .filter(|e| e.status != scope_runtime::record::EpisodeStatus::Finished)
            .count();
        if got.len() != distinct.len() || distinct != (0..*planned).collect() {
            problems.push(format!("{id}: planned {planned}, recorded {got:?}"));
        }
        assert_eq!(
            store.run(id).unwrap().status,
            scope_eval::store::RunStatus::Finished
        );
    }
    let planned_total: u32 = runs.iter().map(|(_, n)| n).sum();
    // Every daemon's log (one file per start).
    let logs: Vec<(String, String)> = std::fs::read_dir(dir.path())
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("daemon-"))
        .map(|e| {
            let text = std::fs::read_to_string(e.path()).unwrap();
            (e.file_name().to_string_lossy().into_owned(), text)
        })
        .collect();
    assert_eq!(logs.len(), KILLS + 1);
    let requeued: usize = logs
        .iter()
        .map(|(_, t)| {
            t.matches("re-queueing a run the previous daemon did not finish")
                .count()
        })
        .sum();

    // Shared memory. The last daemon stopped cleanly: nothing of it may remain. The killed ones
    // never dropped their nodes, and iceoryx2 cleans a dead node up only when a node of the
    // *same* prefix is created (every daemon process has its own, `scoped_<pid>_<n>`); so each
    // daemon removes, when it starts, what dead daemons left
    // (`transport::remove_dead_process_files`). The last daemon started after the last kill:
    // nothing of any killed daemon may remain either.
    let (last_left, _, _) = leftovers(pid);
    let mut killed_left = (0, 0, 0);
    for p in &killed_pids {
        let (files, apparent, held) = leftovers(*p);
        killed_left.0 += files.len();
        killed_left.1 += apparent;
        killed_left.2 += held;
        scope_runtime::transport::remove_leftovers(&format!("scoped_{p}_")).unwrap();
    }

    println!(
        "soak: {} runs, {} cancels, {} resumes, {} kills ({requeued} runs re-queued by a \
         restarted daemon); episodes planned {planned_total}, recorded {recorded_total} (failed \
         {failed_eps}), lost {lost}, duplicated {duplicated}",
        runs.len(),
        counts.cancels,
        counts.resumes,
        counts.kills
    );
    println!(
        "soak: RSS of the last daemon (pid {pid}): {rss_warm} kB after its first {WARM_RUNS} \
         finished runs, {rss_end} kB after the soak (ratio {:.2})",
        rss_end as f64 / rss_warm as f64
    );
    println!(
        "soak: iceoryx2 files left by the SIGKILLed daemons: {} ({:.1} MB apparent, {:.1} MB held \
         in /dev/shm); by the SIGTERMed one: {}",
        killed_left.0,
        killed_left.1 as f64 / 1e6,
        killed_left.2 as f64 / 1e6,
        last_left.len()
    );
    assert_eq!(
        (killed_left.0, last_left.len()),
        (0, 0),
        "iceoryx2 files left by the daemons (killed, last)"
    );
    assert!(problems.is_empty(), "{}", problems.join("\n"));
    assert_eq!((lost, duplicated, failed_eps), (0, 0, 0));
    assert!(runs.len() >= 100 && counts.kills >= 5);
    for (name, text) in &logs {
        assert!(!text.contains("panicked"), "{name}:\n{text}");
    }
    assert!(
        rss_end as f64 <= 1.5 * rss_warm as f64,
        "RSS grew from {rss_warm} kB to {rss_end} kB"
    );
    assert!(last_left.is_empty(), "{last_left:?}");
}
