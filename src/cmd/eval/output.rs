//! Where `scope eval` writes: the results directory (checked before a run, its JSON lines
//! appended as episodes end and rewritten from the store after a resume) and the result store
//! (opened with a message saying why it cannot be written).

use super::super::{Classify as _, CmdResult, bad_input};
use scope_eval::store::Store;
use scope_runtime::record::EpisodeRecord;
use std::io::Write as _;
use std::path::Path;

pub(super) fn append_line<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), String> {
    let line = serde_json::to_string(value).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    writeln!(f, "{line}").map_err(|e| format!("{}: {e}", path.display()))
}

pub(super) fn prepare_out(out: &Path) -> CmdResult<()> {
    if out.join("episodes.jsonl").exists() || out.join("summary.json").exists() {
        return Err(bad_input(anyhow::anyhow!(
            "results directory {} already holds a run (episodes.jsonl / summary.json); choose another --out",
            out.display()
        )));
    }
    std::fs::create_dir_all(out)
        .input_ctx(|| format!("cannot create results directory {}", out.display()))?;
    let probe = out.join(".write-test");
    std::fs::write(&probe, b"")
        .input_ctx(|| format!("results directory {} is not writable", out.display()))?;
    let _ = std::fs::remove_file(probe);
    Ok(())
}

pub(super) fn open_store(path: &Path) -> CmdResult<Store> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).input_ctx(|| {
            format!(
                "cannot create the directory of result store {}",
                path.display()
            )
        })?;
    }
    Store::open(path).input_ctx(|| {
        let why = writable_problem(path).unwrap_or_default();
        format!("cannot use result store {}{why}", path.display())
    })
}

/// Why the store at `path` cannot be written, when that is the reason (a read-only file system,
/// no write permission on the file or its directory): `": <why>"`, for the error message.
pub(super) fn writable_problem(path: &Path) -> Option<String> {
    let probe = if path.exists() {
        std::fs::OpenOptions::new().append(true).open(path).err()
    } else {
        let dir = path.parent().filter(|d| !d.as_os_str().is_empty())?;
        let p = dir.join(format!(".scope-write-probe-{}", std::process::id()));
        let r = std::fs::File::create(&p);
        let _ = std::fs::remove_file(&p);
        r.err()
    }?;
    Some(match probe.kind() {
        std::io::ErrorKind::ReadOnlyFilesystem => ": it is on a read-only file system".to_owned(),
        std::io::ErrorKind::PermissionDenied => {
            ": it is read-only for this user (no write permission on it or its directory)"
                .to_owned()
        }
        _ => format!(": it cannot be opened for writing: {probe}"),
    })
}

/// Rewrites the results directory's JSON lines from the store (canonical order, every episode
/// exactly once), so they match the store after a resume.
pub(super) fn export_lines(out: &Path, episodes: &[EpisodeRecord]) -> CmdResult {
    let subs = out.join("subtasks.jsonl");
    let eps = out.join("episodes.jsonl");
    let mut s = String::new();
    let mut e = String::new();
    for rec in episodes {
        for sub in &rec.subtasks {
            s.push_str(&serde_json::to_string(sub).work_ctx(|| "subtask row".to_owned())?);
            s.push('\n');
        }
        let mut slim = rec.clone();
        slim.subtasks.clear();
        slim.exchanges.clear();
        slim.views.clear();
        e.push_str(&serde_json::to_string(&slim).work_ctx(|| "episode row".to_owned())?);
        e.push('\n');
    }
    std::fs::write(&subs, s).work_ctx(|| format!("cannot write {}", subs.display()))?;
    std::fs::write(&eps, e).work_ctx(|| format!("cannot write {}", eps.display()))
}
