//! Tests of the result store: round trips, reopening, refusals of files that are not ours,
//! upgrades in place, transactions that leave nothing behind.

use super::write::write_episode;
use super::*;
use crate::metrics::tests::rec;
use scope_runtime::record::{DecisionRow, EpisodeRecord, EpisodeStatus, SubtaskEnd, SubtaskRecord};
use scope_runtime::spec::{Benchmark, GoalKindTag};
use std::collections::BTreeSet;
use std::time::Instant;

pub(super) fn run_row(id: &str) -> RunRow {
    RunRow::new(
        id,
        "[agent]\nhfov_deg = 120.0\n",
        7,
        "scope",
        Benchmark::Goat,
    )
}

fn subtask(ep: u32, i: usize) -> SubtaskRecord {
    let mut s = rec(
        GoalKindTag::Object,
        Some(i.is_multiple_of(2)),
        Some(0.1 * i as f64),
        Some(3),
    );
    s.episode_index = ep;
    s.episode_id = format!("ep-{ep}");
    s.scene = "house-0".into();
    s.subtask = i;
    s
}

fn episode(index: u32, subtasks: usize) -> EpisodeRecord {
    EpisodeRecord {
        index,
        id: format!("ep-{index}"),
        scene: "house-0".into(),
        benchmark: Benchmark::Goat,
        status: EpisodeStatus::Finished,
        subtasks: (0..subtasks).map(|i| subtask(index, i)).collect(),
        steps: 11,
        wall_s: 1.25,
        map_bytes: 123_456,
        exchanges: Vec::new(),
        views: Vec::new(),
        images: Vec::new(),
    }
}

fn exchange(seq: u32) -> Exchange {
    Exchange {
        seq,
        kind: "potential".into(),
        latency_s: 0.731,
        prompt_tokens: 1234,
        completion_tokens: 56,
        status: "ok".into(),
        response_text: "Potential: 4.5\nbecause ✓".into(),
        image_hashes: vec!["ab12".into(), "cd34".into()],
        subtask: seq % 2,
        step: seq / 2,
        call: format!("potential f{seq} #1"),
        prompt_text: format!("Judge <image 1> against <image 2> ({seq}) ✓"),
        request_hash: format!("{seq:064x}"),
    }
}

/// `ep` as the store reads it back after recording it with `xs`: with those exchanges.
fn with_exchanges(mut ep: EpisodeRecord, xs: &[Exchange]) -> EpisodeRecord {
    ep.exchanges = xs.to_vec();
    ep
}

pub(super) fn tmp() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("results.sqlite");
    (dir, path)
}

/// A varied, awkward episode: failed, Unicode, every optional both set and unset.
fn awkward_episode() -> EpisodeRecord {
    let mut ep = episode(3, 3);
    ep.status = EpisodeStatus::Failed("policy actor panicked: «index out of range»".into());
    ep.wall_s = 0.1 + 0.2;
    ep.map_bytes = usize::MAX >> 2;
    let s = &mut ep.subtasks[1];
    s.goal_type = GoalKindTag::Question;
    s.goal = "What colour is the sofa? 🛋️ 'quoted' \"double\"".into();
    s.success = None;
    s.spl = None;
    s.d_gt_m = None;
    s.final_distance_m = None;
    s.path_m = 1.0e-7;
    s.end = SubtaskEnd::Answered;
    s.chosen_instance = None;
    s.chosen_correct = None;
    s.final_confidence = None;
    s.forced = true;
    s.answer = Some("grey".into());
    s.reference_answer = Some("light grey".into());
    s.trajectory = vec![];
    s.decisions.push(DecisionRow {
        step: 3,
        attempt: 2,
        choice: "malformed: no choice line".into(),
        confidence: None,
        verdict: Some("reject".into()),
        reason: String::new(),
        potentials: vec![(1, 3.25), (4, -0.5)],
    });
    s.vlm.calls.insert("decision-eqa".into(), 4);
    s.vlm.failed.insert("decision-eqa".into(), 1);
    s.vlm.prompt_tokens = u64::from(u32::MAX) * 3;
    s.vlm.cost_usd = 0.1 + 0.7;
    s.vlm.latency_s = 1.0 / 3.0;
    s.vlm.critical_s = 2.0 / 7.0;
    ep.subtasks[2].end = SubtaskEnd::AttemptsExhausted;
    ep.subtasks[2].decisions.clear();
    ep.subtasks[2].trajectory = vec![[f32::MIN_POSITIVE, -0.0, 1.0e30], [0.1, 0.2, 0.3]];
    ep
}

#[test]
fn a_store_from_before_the_status_reason_column_is_upgraded_in_place() {
    let (_dir, path) = tmp();
    {
        let mut store = Store::open(&path).unwrap();
        store.create_run(&run_row("old")).unwrap();
        store
            .conn
            .execute_batch("ALTER TABLE runs DROP COLUMN status_reason")
            .unwrap();
    }
    let mut store = Store::open(&path).unwrap();
    assert_eq!(store.run_failure("old").unwrap(), None);
    store.set_run_failed("old", "why").unwrap();
    assert_eq!(store.run_failure("old").unwrap().as_deref(), Some("why"));
    assert!(store.integrity_check().unwrap());
}

#[test]
fn a_store_from_before_the_potentials_column_is_upgraded_in_place() {
    let (_dir, path) = tmp();
    {
        let mut store = Store::open(&path).unwrap();
        store.create_run(&run_row("old")).unwrap();
        store
            .conn
            .execute_batch("ALTER TABLE decisions DROP COLUMN potentials_json")
            .unwrap();
    }
    let mut store = Store::open(&path).unwrap();
    let ep = awkward_episode();
    store.record_episode("old", &ep, &[]).unwrap();
    let back = store.episodes("old").unwrap();
    assert_eq!(
        back[0].subtasks[1].decisions[1].potentials,
        [(1, 3.25), (4, -0.5)]
    );
    assert!(store.integrity_check().unwrap());
}

#[test]
fn round_trip_and_reopen() {
    let (_dir, path) = tmp();
    let mut store = Store::open(&path).unwrap();
    let run = run_row("r1");
    store.create_run(&run).unwrap();
    assert_eq!(store.run("r1").unwrap(), run);
    assert_eq!(run.config_hash.len(), 64);
    let a = awkward_episode();
    let b = episode(0, 2);
    store
        .record_episode("r1", &a, &[exchange(0), exchange(1)])
        .unwrap();
    store.record_episode("r1", &b, &[]).unwrap();
    // Read back by queue index, equal to what was written.
    let a_back = with_exchanges(a.clone(), &[exchange(0), exchange(1)]);
    assert_eq!(
        store.episodes("r1").unwrap(),
        vec![b.clone(), a_back.clone()]
    );
    assert_eq!(
        store.finished_episodes("r1").unwrap(),
        BTreeSet::from([0, 3])
    );
    assert_eq!(
        store.exchanges("r1", 3).unwrap(),
        vec![exchange(0), exchange(1)]
    );
    assert!(store.exchanges("r1", 0).unwrap().is_empty());
    assert!(store.integrity_check().unwrap());
    drop(store);
    // Survives closing and reopening.
    let store = Store::open(&path).unwrap();
    assert_eq!(store.episodes("r1").unwrap(), vec![b, a_back]);
    assert_eq!(store.list_runs().unwrap(), vec![run]);
    let mode: String = store
        .conn
        .pragma_query_value(None, "journal_mode", |r| r.get(0))
        .unwrap();
    assert_eq!(mode, "wal");
    let sync: i64 = store
        .conn
        .pragma_query_value(None, "synchronous", |r| r.get(0))
        .unwrap();
    assert_eq!(sync, 1, "synchronous = NORMAL");
    let schema: String = store
        .conn
        .query_row(
            "SELECT value FROM meta WHERE key = 'schema_version'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(schema, SCHEMA_VERSION.to_string());
}

#[test]
fn runs_are_unique_listed_and_updatable() {
    let (_dir, path) = tmp();
    let mut store = Store::open(&path).unwrap();
    let mut r2 = run_row("b");
    r2.created_at_unix_s = 10;
    r2.seed = u64::MAX;
    r2.benchmark = Benchmark::Aeqa;
    let mut r1 = run_row("a");
    r1.created_at_unix_s = 20;
    store.create_run(&r2).unwrap();
    store.create_run(&r1).unwrap();
    assert!(matches!(
        store.create_run(&run_row("a")),
        Err(StoreError::RunExists { run_id, .. }) if run_id == "a"
    ));
    assert_eq!(store.list_runs().unwrap(), vec![r2.clone(), r1.clone()]);
    store.set_run_status("a", RunStatus::Cancelled).unwrap();
    assert_eq!(store.run("a").unwrap().status, RunStatus::Cancelled);
    assert_eq!(store.run_failure("a").unwrap(), None);
    store
        .set_run_failed("a", "VLM endpoint http://x/v1: 20 of 20 calls failed")
        .unwrap();
    assert_eq!(store.run("a").unwrap().status, RunStatus::Failed);
    assert_eq!(
        store.run_failure("a").unwrap().as_deref(),
        Some("VLM endpoint http://x/v1: 20 of 20 calls failed")
    );
    // Resumed: no longer failed, the reason goes.
    store.set_run_status("a", RunStatus::Queued).unwrap();
    assert_eq!(store.run_failure("a").unwrap(), None);
    store.set_run_status("a", RunStatus::Failed).unwrap();
    assert_eq!(store.run_failure("a").unwrap().as_deref(), Some(""));
    assert!(store.run_failure("nope").is_err());
    assert_eq!(store.run("b").unwrap().seed, u64::MAX);
    assert_eq!(
        config_hash(""),
        "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
    );
}

#[test]
fn unknown_run_everywhere() {
    let (_dir, path) = tmp();
    let mut store = Store::open(&path).unwrap();
    let unknown = |r: Result<(), StoreError>| {
        let err = r.unwrap_err();
        assert!(matches!(&err, StoreError::UnknownRun { run_id, .. } if run_id == "nope"));
        assert!(
            err.to_string().ends_with(&path.display().to_string()),
            "{err}"
        );
    };
    unknown(store.run("nope").map(|_| ()));
    unknown(store.episodes("nope").map(|_| ()));
    unknown(store.finished_episodes("nope").map(|_| ()));
    unknown(store.set_run_status("nope", RunStatus::Finished));
    unknown(store.record_episode("nope", &episode(0, 1), &[]));
    // The failed record left no orphan rows.
    let n: i64 = store
        .conn
        .query_row("SELECT count(*) FROM episodes", [], |r| r.get(0))
        .unwrap();
    assert_eq!(n, 0);
}

#[test]
fn double_record_is_an_error_and_changes_nothing() {
    let (_dir, path) = tmp();
    let mut store = Store::open(&path).unwrap();
    store.create_run(&run_row("r")).unwrap();
    let first = episode(5, 2);
    store.record_episode("r", &first, &[exchange(0)]).unwrap();
    let mut second = episode(5, 4);
    second.wall_s = 99.0;
    let err = store
        .record_episode("r", &second, &[exchange(0)])
        .unwrap_err();
    assert!(
        matches!(
            err,
            StoreError::AlreadyRecorded {
                episode_index: 5,
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(
        store.episodes("r").unwrap(),
        vec![with_exchanges(first, &[exchange(0)])]
    );
    assert_eq!(store.exchanges("r", 5).unwrap().len(), 1);
    // The same index in another run is a different episode.
    store.create_run(&run_row("r2")).unwrap();
    store.record_episode("r2", &second, &[]).unwrap();
    assert_eq!(store.finished_episodes("r2").unwrap(), BTreeSet::from([5]));
}

#[test]
fn inconsistent_subtasks_are_refused() {
    let (_dir, path) = tmp();
    let mut store = Store::open(&path).unwrap();
    store.create_run(&run_row("r")).unwrap();
    let mut ep = episode(1, 2);
    ep.subtasks[1].episode_id = "other".into();
    assert!(matches!(
        store.record_episode("r", &ep, &[]),
        Err(StoreError::Inconsistent { .. })
    ));
    let mut ep = episode(1, 2);
    ep.subtasks[1].subtask = 0;
    assert!(matches!(
        store.record_episode("r", &ep, &[]),
        Err(StoreError::Inconsistent { .. })
    ));
    assert!(store.finished_episodes("r").unwrap().is_empty());
}

#[test]
fn uncommitted_or_failed_transactions_leave_nothing() {
    let (_dir, path) = tmp();
    let mut store = Store::open(&path).unwrap();
    store.create_run(&run_row("r")).unwrap();
    {
        let p = store.path.clone();
        let tx = store.conn.transaction().unwrap();
        write_episode(&tx, &p, "r", &episode(0, 3), &[exchange(0)]).unwrap();
        // Dropped without commit: rolled back.
    }
    assert!(store.finished_episodes("r").unwrap().is_empty());
    assert!(store.episodes("r").unwrap().is_empty());
    // A failure after the episode, subtask and decision rows were written (two exchanges
    // with the same seq) rolls the whole episode back.
    let err = store
        .record_episode("r", &episode(0, 3), &[exchange(0), exchange(0)])
        .unwrap_err();
    assert!(matches!(err, StoreError::Sqlite { .. }), "{err}");
    for table in ["episodes", "subtasks", "decisions", "vlm_exchanges"] {
        let n: i64 = store
            .conn
            .query_row(&format!("SELECT count(*) FROM {table}"), [], |r| r.get(0))
            .unwrap();
        assert_eq!(n, 0, "{table}");
    }
    // And the episode can then be recorded for real.
    store
        .record_episode("r", &episode(0, 3), &[exchange(0)])
        .unwrap();
    assert_eq!(store.finished_episodes("r").unwrap(), BTreeSet::from([0]));
    drop(store);
    // Not even a reopened connection sees the rolled-back work.
    let store = Store::open(&path).unwrap();
    assert_eq!(
        store.episodes("r").unwrap(),
        vec![with_exchanges(episode(0, 3), &[exchange(0)])]
    );
}

#[test]
fn random_bytes_are_refused_untouched() {
    let (_dir, path) = tmp();
    // Deterministic pseudo-random bytes (xorshift), 8 KiB.
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let bytes: Vec<u8> = (0..8192)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect();
    std::fs::write(&path, &bytes).unwrap();
    let err = Store::open(&path).unwrap_err();
    assert!(matches!(err, StoreError::NotSqlite { .. }), "{err}");
    assert!(err.to_string().contains(&path.display().to_string()));
    assert_eq!(std::fs::read(&path).unwrap(), bytes);
    // The SQLite magic followed by garbage: still refused, still untouched.
    let mut fake = b"SQLite format 3\0".to_vec();
    fake.extend_from_slice(&bytes[..4096]);
    std::fs::write(&path, &fake).unwrap();
    let err = Store::open(&path).unwrap_err();
    assert!(
        matches!(
            err,
            StoreError::NotSqlite { .. } | StoreError::Open { .. } | StoreError::Foreign { .. }
        ),
        "{err}"
    );
    assert_eq!(std::fs::read(&path).unwrap(), fake);
    // A short text file.
    std::fs::write(&path, b"hello").unwrap();
    assert!(matches!(
        Store::open(&path),
        Err(StoreError::NotSqlite { .. })
    ));
    assert_eq!(std::fs::read(&path).unwrap(), b"hello");
}

#[test]
fn foreign_sqlite_databases_are_refused_untouched() {
    let (dir, path) = tmp();
    {
        let c = Connection::open(&path).unwrap();
        c.execute_batch(
            "CREATE TABLE notes(id INTEGER PRIMARY KEY, body TEXT);
                         INSERT INTO notes(body) VALUES ('keep me');",
        )
        .unwrap();
    }
    let before = std::fs::read(&path).unwrap();
    let err = Store::open(&path).unwrap_err();
    assert!(
        matches!(
            err,
            StoreError::Foreign {
                application_id: 0,
                tables: 1,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().ends_with(&path.display().to_string()));
    assert_eq!(std::fs::read(&path).unwrap(), before);
    // Another application's id, even without tables.
    let other = dir.path().join("other.sqlite");
    {
        let c = Connection::open(&other).unwrap();
        c.pragma_update(None, "application_id", 0x1234_5678)
            .unwrap();
    }
    let before = std::fs::read(&other).unwrap();
    assert!(matches!(
        Store::open(&other),
        Err(StoreError::Foreign {
            application_id: 0x1234_5678,
            ..
        })
    ));
    assert_eq!(std::fs::read(&other).unwrap(), before);
    // A foreign database in WAL mode (read-only inspection must not checkpoint it).
    let wal = dir.path().join("wal.sqlite");
    {
        let c = Connection::open(&wal).unwrap();
        let _: String = c
            .pragma_update_and_check(None, "journal_mode", "WAL", |r| r.get(0))
            .unwrap();
        c.execute_batch("CREATE TABLE t(x); INSERT INTO t VALUES (1);")
            .unwrap();
    }
    let before = std::fs::read(&wal).unwrap();
    assert!(matches!(
        Store::open(&wal),
        Err(StoreError::Foreign { tables: 1, .. })
    ));
    assert_eq!(std::fs::read(&wal).unwrap(), before);
    // An empty file is adopted.
    let empty = dir.path().join("empty.sqlite");
    std::fs::write(&empty, b"").unwrap();
    Store::open(&empty).unwrap();
}

#[test]
fn newer_schema_is_refused_untouched() {
    let (_dir, path) = tmp();
    {
        let mut store = Store::open(&path).unwrap();
        store.create_run(&run_row("r")).unwrap();
    }
    {
        let c = Connection::open(&path).unwrap();
        c.pragma_update(None, "user_version", SCHEMA_VERSION + 1)
            .unwrap();
    }
    let before = std::fs::read(&path).unwrap();
    let err = Store::open(&path).unwrap_err();
    assert!(
        matches!(err, StoreError::NewerSchema { found, supported, .. }
            if found == SCHEMA_VERSION + 1 && supported == SCHEMA_VERSION),
        "{err}"
    );
    assert_eq!(std::fs::read(&path).unwrap(), before);
}

#[test]
fn read_only_directory() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let ro = dir.path().join("ro");
    std::fs::create_dir(&ro).unwrap();
    std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o555)).unwrap();
    // Root ignores directory permissions: find out by trying.
    let writable = std::fs::write(ro.join("probe"), b"x").is_ok();
    let path = ro.join("results.sqlite");
    let result = Store::open(&path);
    if writable {
        // Running as root: the directory is writable after all, so the store must open.
        let mut store = result.unwrap();
        store.create_run(&run_row("r")).unwrap();
    } else {
        let err = result.unwrap_err();
        assert!(matches!(err, StoreError::Open { .. }), "{err}");
        assert!(
            err.to_string().contains(&path.display().to_string()),
            "{err}"
        );
        assert!(!path.exists());
    }
    std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o755)).unwrap();
    // A missing directory fails the same way, for everyone.
    let missing = dir.path().join("no/such/dir/results.sqlite");
    let err = Store::open(&missing).unwrap_err();
    assert!(matches!(err, StoreError::Open { .. }), "{err}");
    assert!(
        err.to_string().ends_with(&missing.display().to_string()),
        "{err}"
    );
}

#[test]
fn time_to_record_a_ten_subtask_episode() {
    let (_dir, path) = tmp();
    let mut store = Store::open(&path).unwrap();
    store.create_run(&run_row("r")).unwrap();
    let mut ep = episode(0, 10);
    for s in &mut ep.subtasks {
        s.trajectory = (0..60)
            .map(|i| [i as f32 * 0.5, 0.0, -(i as f32)])
            .collect();
        s.decisions = (0..60)
            .map(|i| DecisionRow {
                step: i,
                attempt: 1,
                choice: format!("frontier {i}"),
                confidence: Some(55.0),
                verdict: None,
                reason: "the hallway leads on".into(),
                potentials: vec![(i, 2.0), (i + 1, 3.5)],
            })
            .collect();
    }
    let exchanges: Vec<Exchange> = (0..120).map(exchange).collect();
    let mut times = Vec::new();
    for i in 0..5 {
        ep.index = i;
        for s in &mut ep.subtasks {
            s.episode_index = i;
        }
        let t0 = Instant::now();
        store.record_episode("r", &ep, &exchanges).unwrap();
        times.push(t0.elapsed());
    }
    // Reported, not asserted (no wall-clock assertions in tests).
    println!(
        "record_episode (10 subtasks, 600 decisions, 120 exchanges): {:?} per episode \
         (5 runs: {times:?})",
        times.iter().sum::<Duration>() / 5
    );
    assert_eq!(store.finished_episodes("r").unwrap().len(), 5);
}

#[test]
fn images_stored_ahead_are_kept_once_and_missing_ones_are_named() {
    use scope_vlm::encode::EncodedImage;
    use std::sync::Arc;
    let (_dir, path) = tmp();
    let mut store = Store::open(&path).unwrap();
    store.create_run(&run_row("r1")).unwrap();
    let a = Arc::new(EncodedImage::from_file("image/png", vec![1, 2, 3]));
    let b = Arc::new(EncodedImage::from_file("image/jpeg", vec![4, 5]));
    assert_eq!(store.put_images("r1", &[a.clone(), b.clone()]).unwrap(), 2);
    assert_eq!(
        store.put_images("r1", std::slice::from_ref(&a)).unwrap(),
        0,
        "kept once"
    );
    let got = store.image("r1", &a.hash()).unwrap().unwrap();
    assert_eq!((got.mime.as_str(), got.data), ("image/png", vec![1, 2, 3]));
    let c = EncodedImage::from_file("image/png", vec![9]).hash();
    let (ha, hc) = (a.hash(), c.clone());
    assert_eq!(
        store
            .missing_images("r1", [ha.as_str(), hc.as_str(), hc.as_str()])
            .unwrap(),
        vec![c]
    );
    // Another run has none of them; an unknown run takes nothing.
    assert_eq!(
        store.missing_images("r2", [ha.as_str()]).unwrap(),
        vec![ha.clone()]
    );
    assert!(matches!(
        store.put_images("r2", &[a]),
        Err(StoreError::UnknownRun { .. })
    ));
    assert!(store.integrity_check().unwrap());
}
