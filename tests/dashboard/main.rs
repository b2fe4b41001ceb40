//! Browser and secrecy checks of `scope serve`, over real HTTP against a real daemon:
//! - headless Chromium renders the dashboard with the live map of a running episode, and a
//!   second screenshot, taken after the episode's step advanced, differs from the first;
//! - headless Chromium renders the episode page of a running episode (its forward view loaded,
//!   frontier cards with values, the decision prompt of the sight JSON), the page follows the
//!   event stream (its title's step advances while it stays open), and once the run finished
//!   the page shows the last recorded step with its view served from the store by hash;
//! - a VLM API key (run with the `openai` backend against `scope vlm-sim serve`) never reaches
//!   the debug log, the Chrome trace, the store files or any response body (the episode page,
//!   its sight and every picture it names, live and recorded, included), and neither the key
//!   nor request-header text reaches a stored prompt or answer, `scope transcript --json` or
//!   the pages of `scope report`.
//!
//! Chromium (Debian package `chromium`) is required: `.ci/run` installs it. Without it the
//! browser test fails rather than skipping. `SCOPE_DASHBOARD_SHOT=FILE` also writes the second
//! screenshot to FILE (used to refresh `docs/dashboard.png`).
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[path = "../support/mod.rs"]
mod support;

mod episode;
mod leak;

use support::chromium::{CHROMIUM_FLAGS, chromium, run_chromium, tail};
use support::{Proc, free_port, sets};

const BIN: &str = env!("CARGO_BIN_EXE_scope");
const DAEMON_TOML: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/config/daemon.toml");
const LEAK_KEY: &str = "sk-leak-check-7f3a9c";

/// Small runs: 96² views, 10 steps per subtask; `time_scale` sets the surrogate's pace.
fn small(time_scale: f64) -> Vec<String> {
    sets(&[
        "agent.image_width=96",
        "agent.image_height=96",
        "map.frontier.snapshot_size_px=96",
        &format!("vlm.surrogate.time_scale={time_scale}"),
        "runtime.step_budget_min=10",
        "runtime.step_budget_area_factor=0.0",
        "runtime.parallel_episodes=2",
    ])
}

struct Daemon {
    proc: Proc,
    addr: String,
    stderr: PathBuf,
}

impl Daemon {
    /// `scope [global] --config daemon.toml serve --bind 127.0.0.1:0 --db DIR/daemon.db [args]`,
    /// stderr to `stderr`; waits for the "listening on http://ADDR/" line.
    fn start(
        dir: &Path,
        global: &[String],
        args: &[String],
        env: &[(&str, &str)],
        stderr: &Path,
    ) -> Daemon {
        let mut cmd = Command::new(BIN);
        cmd.args(global)
            .args([
                "--config",
                DAEMON_TOML,
                "serve",
                "--bind",
                "127.0.0.1:0",
                "--db",
            ])
            .arg(dir.join("daemon.db"))
            .args(args)
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(stderr).unwrap());
        if global.iter().any(|a| a.starts_with("-v")) {
            cmd.env_remove("RUST_LOG"); // RUST_LOG would override -v
        } else {
            cmd.env("RUST_LOG", "info");
        }
        for (k, v) in env {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().unwrap();
        let out = child.stdout.take().unwrap();
        let proc = Proc(child);
        let mut lines = BufReader::new(out).lines();
        let addr = loop {
            let Some(Ok(line)) = lines.next() else {
                panic!(
                    "daemon exited before listening: {}",
                    std::fs::read_to_string(stderr).unwrap_or_default()
                );
            };
            if let Some(rest) = line.split("http://").nth(1) {
                break rest.split('/').next().unwrap().to_owned();
            }
        };
        std::thread::spawn(move || for _ in lines {});
        Daemon {
            proc,
            addr,
            stderr: stderr.to_owned(),
        }
    }

    fn sigterm_and_wait(&mut self, limit: Duration) -> std::process::ExitStatus {
        let ok = Command::new("kill")
            .args(["-TERM", &self.proc.0.id().to_string()])
            .status()
            .unwrap();
        assert!(ok.success());
        let t = Instant::now();
        loop {
            if let Some(s) = self.proc.0.try_wait().unwrap() {
                return s;
            }
            assert!(
                t.elapsed() < limit,
                "daemon did not exit within {limit:?} of SIGTERM; log: {}",
                tail(&self.stderr)
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

/// One HTTP/1.1 request over a fresh connection; returns the status and the (de-chunked) body.
fn http(addr: &str, method: &str, path: &str, body: Option<&str>) -> (u16, Vec<u8>) {
    support::http(addr, method, path, body, &[])
}

fn json(addr: &str, method: &str, path: &str, body: Option<&str>) -> (u16, Value) {
    let (status, b) = http(addr, method, path, body);
    let v = serde_json::from_slice(&b)
        .unwrap_or_else(|_| Value::String(String::from_utf8_lossy(&b).into_owned()));
    (status, v)
}

fn submit(addr: &str, body: &str) -> String {
    let (status, v) = json(addr, "POST", "/api/runs", Some(body));
    assert_eq!(status, 201, "POST /api/runs {body}: {v}");
    v["runs"][0].as_str().unwrap().to_owned()
}

fn wait_for(limit: Duration, what: &str, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(
            t.elapsed() < limit,
            "timed out after {limit:?} waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(150));
    }
}

/// The live views `/api/live` lists now.
fn live(addr: &str) -> Vec<Value> {
    let (status, v) = json(addr, "GET", "/api/live", None);
    assert_eq!(status, 200, "GET /api/live: {v}");
    v["live"].as_array().cloned().unwrap_or_default()
}

/// The live view of one episode, if it is still running.
fn live_of(addr: &str, run: &str, episode: u64) -> Option<Value> {
    live(addr)
        .into_iter()
        .find(|v| v["run"] == run && v["episode"].as_u64() == Some(episode))
}

fn decode(png: &[u8], what: &str) -> image::RgbaImage {
    image::load_from_memory_with_format(png, image::ImageFormat::Png)
        .unwrap_or_else(|e| panic!("{what} is not a PNG ({} bytes): {e}", png.len()))
        .to_rgba8()
}

/// GET a live map; it must be a PNG.
fn fetch_map(addr: &str, url: &str) -> (Vec<u8>, image::RgbaImage) {
    let (status, body) = http(addr, "GET", url, None);
    assert_eq!(
        status,
        200,
        "GET {url}: {}",
        String::from_utf8_lossy(&body[..body.len().min(400)])
    );
    let img = decode(&body, url);
    (body, img)
}

fn distinct_colors(img: &image::RgbaImage) -> std::collections::HashSet<[u8; 4]> {
    img.pixels().map(|p| p.0).collect()
}

/// Pixels that differ between two images (of the overlapping area; a size change counts the rest).
fn pixel_diff(a: &image::RgbaImage, b: &image::RgbaImage) -> usize {
    let (w, h) = (a.width().min(b.width()), a.height().min(b.height()));
    let mut n = 0;
    for y in 0..h {
        for x in 0..w {
            if a.get_pixel(x, y) != b.get_pixel(x, y) {
                n += 1;
            }
        }
    }
    let total = |i: &image::RgbaImage| (i.width() * i.height()) as usize;
    n + total(a).max(total(b)) - (w * h) as usize
}

/// A screenshot of `url` (1280×1000), after the page had 2 s of (virtual) time to load images
/// and run its refresh script.
fn screenshot(bin: &Path, url: &str, file: &Path) -> image::RgbaImage {
    run_chromium(
        bin,
        &[
            format!("--screenshot={}", file.display()),
            "--virtual-time-budget=2000".to_owned(),
        ],
        url,
    );
    let bytes = std::fs::read(file)
        .unwrap_or_else(|e| panic!("chromium wrote no screenshot {}: {e}", file.display()));
    decode(&bytes, &file.display().to_string())
}

/// How many screenshot pixels carry one of `colors` (the map's own, non-grey colours).
fn pixels_with(img: &image::RgbaImage, colors: &std::collections::HashSet<[u8; 3]>) -> usize {
    img.pixels()
        .filter(|p| colors.contains(&[p.0[0], p.0[1], p.0[2]]))
        .count()
}

/// The non-grey opaque colours of a map (the page itself is greys plus a little blue/green text).
fn map_palette(map: &image::RgbaImage) -> std::collections::HashSet<[u8; 3]> {
    map.pixels()
        .filter(|p| p.0[3] == 255)
        .map(|p| [p.0[0], p.0[1], p.0[2]])
        .filter(|c| {
            let (lo, hi) = (*c.iter().min().unwrap(), *c.iter().max().unwrap());
            hi - lo > 24
        })
        .collect()
}

#[test]
fn dashboard_shows_the_live_map_and_refreshes_it_in_headless_chromium() {
    let t0 = Instant::now();
    let chrome = chromium();
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(
        dir.path(),
        &[],
        &small(0.05),
        &[],
        &dir.path().join("daemon.log"),
    );
    let run = submit(&d.addr, r#"{"episodes":2,"parallel":2,"seed":1}"#);

    // A live episode past its first step.
    let mut first = Value::Null;
    wait_for(
        Duration::from_secs(40),
        "a live episode in /api/live",
        || {
            if let Some(v) = live(&d.addr)
                .into_iter()
                .find(|v| v["run"] == run.as_str() && v["step"].as_u64().unwrap_or(0) >= 1)
            {
                first = v;
                true
            } else {
                false
            }
        },
    );
    let episode = first["episode"].as_u64().unwrap();
    let map_url = first["map_url"].as_str().unwrap().to_owned();
    assert!(
        map_url.starts_with(&format!("/api/runs/{run}/episodes/{episode}/map.png")),
        "{first}"
    );
    let (_, map1) = fetch_map(&d.addr, &map_url);
    assert!(
        map1.width() >= 32 && map1.height() >= 32,
        "map {}×{}",
        map1.width(),
        map1.height()
    );
    assert!(
        distinct_colors(&map1).len() >= 3,
        "a trivial map: {} colours",
        distinct_colors(&map1).len()
    );

    // The server-rendered page already carries the map.
    let (status, page) = http(&d.addr, "GET", "/", None);
    assert_eq!(status, 200);
    let page = String::from_utf8(page).unwrap();
    assert!(page.contains(r#"class="live-map""#), "no live map in GET /");
    assert!(
        page.contains(&format!("/api/runs/{run}/episodes/{episode}/map.png")),
        "GET / has no map of {run}/{episode}"
    );

    let url = format!("http://{}/", d.addr);
    let shot1 = screenshot(&chrome, &url, &dir.path().join("shot1.png"));
    let palette = map_palette(&map1);
    let step_after_shot1 =
        live_of(&d.addr, &run, episode)
            .unwrap_or_else(|| panic!("episode {run}/{episode} ended before the first screenshot"))
            ["step"]
            .as_u64()
            .unwrap();

    // The episode moves on; the page (its script refreshing from /api/live) follows.
    wait_for(
        Duration::from_secs(20),
        "the live episode's step to advance",
        || {
            let v = live_of(&d.addr, &run, episode)
                .unwrap_or_else(|| panic!("episode {run}/{episode} ended before it advanced"));
            v["step"].as_u64().unwrap() > step_after_shot1
        },
    );
    let second = live_of(&d.addr, &run, episode)
        .unwrap_or_else(|| panic!("episode {run}/{episode} ended right after it advanced"));
    let (_, map2) = fetch_map(&d.addr, second["map_url"].as_str().unwrap());
    let map_diff = pixel_diff(&map1, &map2);
    assert!(
        map_diff > 0,
        "the map at step {} equals the map at step {}",
        first["step"],
        second["step"]
    );
    let shot2_file = dir.path().join("shot2.png");
    let shot2 = screenshot(&chrome, &url, &shot2_file);
    let dom = run_chromium(
        &chrome,
        &[
            "--dump-dom".to_owned(),
            "--virtual-time-budget=2000".to_owned(),
        ],
        &url,
    );
    let dom = String::from_utf8_lossy(&dom);
    assert!(
        dom.contains(r#"class="live-map""#),
        "the rendered DOM has no live map: {}",
        dom.chars().take(2000).collect::<String>()
    );
    // The live episode and the run's episodes link to their pages.
    let link = format!("href=\"/runs/{run}/episodes/{episode}\"");
    assert!(
        dom.matches(&link).count() >= 2,
        "the dashboard links {run}/{episode} to its page fewer than twice (live map, run row)"
    );

    if let Ok(dest) = std::env::var("SCOPE_DASHBOARD_SHOT") {
        let dest = Path::new(&dest);
        if let Some(parent) = dest.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).unwrap();
        }
        std::fs::copy(&shot2_file, dest)
            .unwrap_or_else(|e| panic!("SCOPE_DASHBOARD_SHOT={}: {e}", dest.display()));
    }

    for (name, shot) in [("first", &shot1), ("second", &shot2)] {
        assert_eq!(
            (shot.width(), shot.height()),
            (1280, 1000),
            "{name} screenshot size"
        );
        // The map is on screen: many pixels carry the map's own colours.
        let on_screen = pixels_with(shot, &palette);
        assert!(
            on_screen >= 200,
            "the {name} screenshot shows no live map ({on_screen} pixels in the map's {} colours)",
            palette.len()
        );
    }
    let diff = pixel_diff(&shot1, &shot2);
    assert!(
        diff >= 20,
        "the screenshots before and after step {step_after_shot1} differ in only {diff} pixels"
    );
    eprintln!(
        "dashboard: map {}×{}, {} map colours, maps at steps {} and {} differ in {map_diff} \
         pixels, screenshots in {diff}, {:?}",
        map1.width(),
        map1.height(),
        palette.len(),
        first["step"],
        second["step"],
        t0.elapsed()
    );
}
