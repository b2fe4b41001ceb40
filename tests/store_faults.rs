//! Store faults end to end (issue 13): `scope eval` against a full disk and a read-only result
//! store. Each fault gives a clear error naming the store, exit code 2, and loses nothing that
//! was recorded before: the earlier run's episodes read back intact, `integrity_check` is ok, and
//! the interrupted run resumes once there is room.
//!
//! Both use a small tmpfs (mounted as root or through password-less sudo): the full disk is
//! that tmpfs filled up but for a few KiB, the read-only store that tmpfs remounted read-only
//! (root ignores file modes, so modes would prove nothing). A file-size limit is no substitute:
//! it also stops iceoryx2 from sizing its shared memory, so the run would fail elsewhere.
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

mod support;

use scope_eval::store::{RunStatus, Store};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// `scope eval` on one small generated episode per house, into `out` and `db`.
fn eval_cmd(out: &Path, db: &Path, episodes: u32) -> Command {
    let mut c = Command::new(support::BIN);
    c.args([
        "eval",
        "--episodes",
        &episodes.to_string(),
        "--parallel",
        "1",
    ])
    .arg("--out")
    .arg(out)
    .arg("--db")
    .arg(db)
    .args(support::small(0.0005))
    .env_remove("RUST_LOG");
    c
}

fn text(o: &Output) -> String {
    format!(
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Runs the first run, which must succeed; returns its id and the episodes it recorded.
fn first_run(dir: &Path, db: &Path) -> (String, usize) {
    let o = eval_cmd(&dir.join("first"), db, 1).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let store = Store::open(db).unwrap();
    let run = store.list_runs().unwrap().remove(0);
    let n = store.episodes(&run.run_id).unwrap().len();
    assert_eq!(n, 1);
    (run.run_id, n)
}

/// The earlier run is intact and the store is consistent.
fn nothing_lost(db: &Path, run: &str, episodes: usize) {
    let store = Store::open(db).unwrap();
    assert!(store.integrity_check().unwrap(), "integrity_check");
    assert_eq!(store.run(run).unwrap().status, RunStatus::Finished);
    let eps = store.episodes(run).unwrap();
    assert_eq!(eps.len(), episodes, "the first run's episodes read back");
    assert!(eps.iter().all(|e| !e.subtasks.is_empty()));
}

fn file_len(p: &Path) -> u64 {
    std::fs::metadata(p).map_or(0, |m| m.len())
}

#[test]
fn a_full_disk_stops_the_run_with_exit_2_and_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    // Room for the first run and, once the filler is gone, the resumed one: four small episodes
    // with their transcripts' images (a few MB each).
    let fs = Tmpfs::mount(&dir.path().join("mnt"), "32m");
    let db = fs.0.join("store.db");
    let (first, n) = first_run(dir.path(), &db);
    // Fill the disk, then give back a little: room to create the next run, not to record an
    // episode of it.
    let filler = fs.0.join("filler");
    {
        use std::io::Write as _;
        let mut f = std::fs::File::create(&filler).unwrap();
        let chunk = vec![0u8; 64 * 1024];
        while f.write_all(&chunk).is_ok() {}
        let _ = f.sync_all();
    }
    let full = file_len(&filler);
    std::fs::OpenOptions::new()
        .write(true)
        .open(&filler)
        .unwrap()
        .set_len(full.saturating_sub(96 * 1024))
        .unwrap();
    let o = eval_cmd(&dir.path().join("second"), &db, 2)
        .output()
        .unwrap();
    let all = text(&o);
    assert_eq!(o.status.code(), Some(2), "{all}");
    assert!(!all.contains("panicked"), "{all}");
    assert!(
        all.contains(&db.display().to_string()) && all.contains("full"),
        "the error names the store and says it is full: {all}"
    );
    eprintln!(
        "full disk (tmpfs 32 MiB, 96 KiB left): {}",
        all.lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or_default()
    );
    std::fs::remove_file(&filler).unwrap();
    nothing_lost(&db, &first, n);
    // With room again, the stopped run resumes and ends with every episode recorded once.
    let second = {
        let store = Store::open(&db).unwrap();
        store
            .list_runs()
            .unwrap()
            .into_iter()
            .find(|r| r.run_id != first)
            .map(|r| r.run_id)
    };
    if let Some(second) = second {
        let o = Command::new(support::BIN)
            .args(["eval", "--resume", &second, "--db"])
            .arg(&db)
            .env_remove("RUST_LOG")
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o));
        let store = Store::open(&db).unwrap();
        let idx: Vec<u32> = store
            .episodes(&second)
            .unwrap()
            .iter()
            .map(|e| e.index)
            .collect();
        assert_eq!(idx, [0, 1], "every episode exactly once after the resume");
        assert!(store.integrity_check().unwrap());
    }
}

/// `mount`/`umount` as root, else through password-less sudo.
fn as_root(tool: &str) -> Command {
    if is_root() {
        Command::new(tool)
    } else {
        let mut c = Command::new("sudo");
        c.args(["-n", tool]);
        c
    }
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
}

/// A small tmpfs mounted for the test (a disk that can be filled, or made read-only) and
/// unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    /// Mounts it; fails the test, saying what it needs, when mounting is not allowed.
    fn mount(at: &Path, size: &str) -> Tmpfs {
        std::fs::create_dir_all(at).unwrap();
        let ok = as_root("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(at)
            .status()
            .is_ok_and(|s| s.success());
        assert!(
            ok,
            "the store-fault tests mount a small tmpfs (a disk to fill, a store to make \
             read-only): run them as root or with password-less sudo"
        );
        Tmpfs(at.to_owned())
    }

    fn remount(&self, mode: &str) {
        let st = as_root("mount")
            .args(["-o", &format!("remount,{mode}")])
            .arg(&self.0)
            .status()
            .unwrap();
        assert!(st.success(), "remount {mode} {}", self.0.display());
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = as_root("umount").arg(&self.0).status();
    }
}

#[test]
fn a_read_only_store_is_a_clear_error_with_exit_2_and_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let fs = Tmpfs::mount(&dir.path().join("mnt"), "64m");
    let db = fs.0.join("store.db");
    let (first, n) = first_run(dir.path(), &db);
    fs.remount("ro");
    let o = eval_cmd(&dir.path().join("second"), &db, 1)
        .output()
        .unwrap();
    fs.remount("rw");
    let all = text(&o);
    assert_eq!(o.status.code(), Some(2), "{all}");
    assert!(!all.contains("panicked"), "{all}");
    assert!(
        all.contains(&db.display().to_string()),
        "the error names the store: {all}"
    );
    assert!(
        all.contains("read-only file system"),
        "the error says read-only: {all}"
    );
    eprintln!(
        "read-only store: {}",
        all.lines()
            .find(|l| l.starts_with("error"))
            .unwrap_or_default()
    );
    nothing_lost(&db, &first, n);
}
