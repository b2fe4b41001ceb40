//! Shared helpers of the bridge tests: the interpreter, the stand-in, scene files, an isolated
//! iceoryx2 root and prefix per test, and the leftover check.

#![allow(dead_code)]
#![allow(clippy::unwrap_used, clippy::expect_used)] // a test fails loudly on a broken setup

use scope_habitat::{BridgeOptions, BridgeSpawn};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

/// The interpreter with `scope_habitat` installed, from `SCOPE_BRIDGE_PYTHON`.
pub fn python() -> String {
    match std::env::var("SCOPE_BRIDGE_PYTHON") {
        Ok(p) if !p.trim().is_empty() => p,
        _ => panic!(
            "SCOPE_BRIDGE_PYTHON is not set: run `bash .ci/run` (it creates target/bridge-venv and \
             sets it) or set it to a Python with `pip install -e ./bridge[test]`"
        ),
    }
}

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The stand-in `habitat_sim` folder (for `PYTHONPATH`).
pub fn standin() -> PathBuf {
    repo().join("bridge/tests/standin")
}

/// One test's isolated iceoryx2 root folder and file prefix, and its scene files.
pub struct TestEnv {
    pub dir: tempfile::TempDir,
    pub iox_prefix: String,
    pub name: String,
}

static COUNTER: AtomicU32 = AtomicU32::new(0);

impl TestEnv {
    pub fn new(name: &str) -> Self {
        let n = COUNTER.fetch_add(1, Ordering::SeqCst);
        Self {
            dir: tempfile::tempdir().unwrap(),
            iox_prefix: format!("shrs{}_{n}_", std::process::id()),
            name: name.to_owned(),
        }
    }

    pub fn iox_root(&self) -> PathBuf {
        self.dir.path().join("iox")
    }

    /// A service prefix unique to this test (and `k`).
    pub fn service_prefix(&self, k: u32) -> String {
        format!("scope-test/{}/{}/{k}", std::process::id(), self.name)
    }

    pub fn options(&self) -> BridgeOptions {
        BridgeOptions {
            iceoryx2_root: Some(self.iox_root()),
            iceoryx2_prefix: Some(self.iox_prefix.clone()),
            connect_timeout: Duration::from_secs(30),
            request_timeout: Duration::from_secs(30),
        }
    }

    /// The bridge configuration file of the tests (small frames, debug log).
    pub fn config_file(&self) -> PathBuf {
        let path = self.dir.path().join("bridge.json");
        let cfg = serde_json::json!({
            "defaults": {"sensor": {"width": 33, "height": 25, "hfov_deg": 90.0}},
            "frames": {"max_width": 64, "max_height": 64},
            "ctl": {"poll_interval_ms": 5},
            "log_level": "debug",
        });
        std::fs::write(&path, serde_json::to_vec(&cfg).unwrap()).unwrap();
        path
    }

    /// Spawn settings for a bridge on the stand-in under service prefix `k`.
    pub fn spawn(&self, k: u32) -> BridgeSpawn {
        BridgeSpawn {
            python: python(),
            service_prefix: self.service_prefix(k),
            options: self.options(),
            config_file: Some(self.config_file()),
            log_level: Some("debug".to_owned()),
            env: vec![(
                "PYTHONPATH".to_owned(),
                standin().to_string_lossy().into_owned(),
            )],
            stop_grace: Duration::from_secs(5),
        }
    }

    /// Writes the stand-in test room (`bridge/tests/scenes.py`) and returns the scene file.
    pub fn scene(&self) -> PathBuf {
        let folder = self.dir.path().join("scenes");
        let script = "import json, sys\nsys.path.insert(0, sys.argv[1])\nimport scenes\n\
                      print(json.dumps(scenes.write_scene(sys.argv[2], semantic=True)))";
        let out = std::process::Command::new(python())
            .arg("-c")
            .arg(script)
            .arg(repo().join("bridge/tests"))
            .arg(&folder)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let paths: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        PathBuf::from(paths["scene"].as_str().unwrap())
    }

    /// iceoryx2 files of this test left behind (the per-prefix global management segment
    /// excepted, which iceoryx2 keeps by design).
    pub fn leftovers(&self) -> Vec<PathBuf> {
        let mut out = Vec::new();
        for sub in ["nodes", "services"] {
            collect(&self.iox_root().join(sub), &mut out);
        }
        if let Ok(entries) = std::fs::read_dir("/dev/shm") {
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if name.starts_with(&self.iox_prefix) && !name.ends_with("global_mgmt") {
                    out.push(e.path());
                }
            }
        }
        out.retain(|p| {
            !p.file_name()
                .is_some_and(|n| n.to_string_lossy().ends_with("global_mgmt"))
        });
        out.sort();
        out
    }

    /// Waits up to 5 s for the leftovers to vanish and returns what remains.
    pub fn wait_clean(&self) -> Vec<PathBuf> {
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        loop {
            let left = self.leftovers();
            if left.is_empty() || std::time::Instant::now() > deadline {
                return left;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for TestEnv {
    fn drop(&mut self) {
        if let Ok(entries) = std::fs::read_dir("/dev/shm") {
            for e in entries.flatten() {
                if e.file_name()
                    .to_string_lossy()
                    .starts_with(&self.iox_prefix)
                {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    }
}

fn collect(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            collect(&p, out);
        } else {
            out.push(p);
        }
    }
}

/// Sends `sig` to `pid`.
pub fn signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) on a child this test started.
    let rc = unsafe { libc::kill(pid as i32, sig) };
    assert_eq!(rc, 0, "kill({pid}, {sig})");
}
