//! Headless Chromium for the browser tests (the dashboard, the episode page, the Workers
//! panel): Debian's `chromium`, which `.ci/run` installs; a missing browser fails, never skips.

use super::Proc;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The Chromium binary: `chromium`, else `chromium-browser`, on PATH. Fails (does not skip).
pub fn chromium() -> PathBuf {
    let path = std::env::var_os("PATH").unwrap_or_default();
    for name in ["chromium", "chromium-browser"] {
        for dir in std::env::split_paths(&path) {
            let p = dir.join(name);
            if p.is_file() {
                return p;
            }
        }
    }
    panic!(
        "headless Chromium is required for the browser tests but neither `chromium` nor \
         `chromium-browser` is on PATH; `.ci/run` installs it (Debian: `apt-get install -y chromium`)"
    );
}

/// The flags of every headless Chromium the tests start.
pub const CHROMIUM_FLAGS: &[&str] = &[
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
];

/// The last 4 000 bytes of a log file (for a failure's message).
pub fn tail(p: &Path) -> String {
    let b = std::fs::read(p).unwrap_or_default();
    String::from_utf8_lossy(&b[b.len().saturating_sub(4000)..]).into_owned()
}

/// Runs headless Chromium with the fixed flags plus `extra`, in a fresh profile and a
/// 1280×1000 window; returns stdout. Fails when it does not exit successfully within 40 s.
pub fn run_chromium(bin: &Path, extra: &[String], url: &str) -> Vec<u8> {
    let profile = tempfile::tempdir().unwrap();
    let out_file = profile.path().join("stdout");
    let err_file = profile.path().join("stderr");
    let mut cmd = Command::new(bin);
    cmd.args(CHROMIUM_FLAGS)
        .arg(format!(
            "--user-data-dir={}",
            profile.path().join("profile").display()
        ))
        .arg("--window-size=1280,1000")
        .args(extra)
        .arg(url)
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out_file).unwrap())
        .stderr(std::fs::File::create(&err_file).unwrap());
    let mut p = Proc(cmd.spawn().unwrap());
    let t = Instant::now();
    let status = loop {
        if let Some(s) = p.0.try_wait().unwrap() {
            break s;
        }
        assert!(
            t.elapsed() < Duration::from_secs(40),
            "chromium {extra:?} {url} did not exit within 40 s; stderr: {}",
            tail(&err_file)
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(
        status.success(),
        "chromium {extra:?} {url}: {status:?}; stderr: {}",
        tail(&err_file)
    );
    std::fs::read(&out_file).unwrap()
}

/// The DOM of `url` after 2 s of (virtual) time for its scripts.
pub fn dump_dom(url: &str) -> String {
    let extra = [
        "--dump-dom".to_owned(),
        "--virtual-time-budget=2000".to_owned(),
    ];
    String::from_utf8_lossy(&run_chromium(&chromium(), &extra, url)).into_owned()
}
