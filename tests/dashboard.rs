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

mod support;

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

fn tail(p: &Path) -> String {
    let b = std::fs::read(p).unwrap_or_default();
    String::from_utf8_lossy(&b[b.len().saturating_sub(4000)..]).into_owned()
}

/// One HTTP/1.1 request over a fresh connection; returns the status and the (de-chunked) body.
fn http(addr: &str, method: &str, path: &str, body: Option<&str>) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let mut req = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    if let Some(b) = body {
        req.push_str(&format!(
            "Content-Type: application/json\r\nContent-Length: {}\r\n",
            b.len()
        ));
    }
    req.push_str("\r\n");
    s.write_all(req.as_bytes()).unwrap();
    if let Some(b) = body {
        s.write_all(b.as_bytes()).unwrap();
    }
    let mut raw = Vec::new();
    let _ = s.read_to_end(&mut raw);
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("an HTTP response");
    let head = String::from_utf8_lossy(&raw[..split]).to_lowercase();
    let status: u16 = head.split_whitespace().nth(1).unwrap().parse().unwrap();
    let mut rest = raw[split + 4..].to_vec();
    if head.contains("transfer-encoding: chunked") {
        let mut out = Vec::new();
        let mut i = 0;
        while let Some(eol) = rest[i..].windows(2).position(|w| w == b"\r\n") {
            let size = usize::from_str_radix(String::from_utf8_lossy(&rest[i..i + eol]).trim(), 16)
                .unwrap_or(0);
            if size == 0 {
                break;
            }
            let start = i + eol + 2;
            out.extend_from_slice(&rest[start..start + size]);
            i = start + size + 2;
        }
        rest = out;
    }
    (status, rest)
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

/// The Chromium binary: `chromium`, else `chromium-browser`, on PATH. Fails (does not skip).
fn chromium() -> PathBuf {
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
        "headless Chromium is required for the dashboard test but neither `chromium` nor \
         `chromium-browser` is on PATH; `.ci/run` installs it (Debian: `apt-get install -y chromium`)"
    );
}

/// The flags of every headless Chromium the tests start.
const CHROMIUM_FLAGS: &[&str] = &[
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
];

/// Runs headless Chromium with the fixed flags plus `extra`, in a fresh profile; returns stdout.
fn run_chromium(bin: &Path, extra: &[String], url: &str) -> Vec<u8> {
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

/// `GET /api/runs/{run}/episodes/{episode}/sight`.
fn sight(addr: &str, run: &str, episode: u64) -> (u16, Value) {
    json(
        addr,
        "GET",
        &format!("/api/runs/{run}/episodes/{episode}/sight"),
        None,
    )
}

/// The opening tag of the element with `id="id"` in a dumped DOM.
fn tag_with_id<'a>(dom: &'a str, id: &str) -> Option<&'a str> {
    let at = dom.find(&format!(" id=\"{id}\""))?;
    let start = dom[..at].rfind('<')?;
    let end = at + dom[at..].find('>')?;
    Some(&dom[start..=end])
}

/// The value of attribute `name` in an opening tag (as the DOM serializer writes it).
fn attr(tag: &str, name: &str) -> Option<String> {
    let key = format!(" {name}=\"");
    let at = tag.find(&key)? + key.len();
    let end = at + tag[at..].find('"')?;
    Some(unescape(&tag[at..end]))
}

/// HTML text as the DOM serializer escapes it, unescaped.
fn unescape(s: &str) -> String {
    s.replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&nbsp;", "\u{a0}")
        .replace("&amp;", "&")
}

/// The decision prompt the page shows: its step and its text, each inline image put back as
/// its `<image n>` placeholder.
fn dom_prompt(dom: &str) -> Option<(u64, String)> {
    let open = tag_with_id(dom, "prompt")?;
    let step = attr(open, "data-step")?.parse().ok()?;
    let start = dom.find(open)? + open.len();
    let body = &dom[start..start + dom[start..].find("</pre>")?];
    let mut text = String::new();
    let mut rest = body;
    while let Some(i) = rest.find("<img") {
        text.push_str(&unescape(&rest[..i]));
        let end = i + rest[i..].find('>')?;
        let n = attr(&rest[i..=end], "data-n")?;
        text.push_str(&format!("<image {n}>"));
        rest = &rest[end + 1..];
    }
    text.push_str(&unescape(rest));
    Some((step, text))
}

/// The frontier cards of a dumped page: (id, value).
fn dom_frontiers(dom: &str) -> Vec<(u64, f64)> {
    dom.match_indices("<figure class=\"frontier\"")
        .filter_map(|(i, _)| {
            let tag = &dom[i..=i + dom[i..].find('>')?];
            let id = attr(tag, "data-id")?.parse().ok()?;
            let value = attr(tag, "data-value")?.parse().ok()?;
            let caption = dom[i..].find("<figcaption>")? + i;
            dom[caption..]
                .starts_with(&format!("<figcaption>#{id} · value "))
                .then_some((id, value))
        })
        .collect()
}

/// The page's status line: (data-state, data-step).
fn dom_status(dom: &str) -> (String, u64) {
    let tag = tag_with_id(dom, "status").unwrap_or_else(|| panic!("no #status in {dom}"));
    (
        attr(tag, "data-state").unwrap_or_default(),
        attr(tag, "data-step")
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("no step in {tag}")),
    )
}

/// The `--dump-dom` of a page (no virtual time: an open event stream never lets it run out;
/// the dump follows the load event, which waits for the images the page put in).
fn dump(bin: &Path, url: &str) -> String {
    String::from_utf8_lossy(&run_chromium(bin, &["--dump-dom".to_owned()], url)).into_owned()
}

/// Lowercase hex SHA-256.
fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest as _;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// A headless Chromium kept open on `url`, with its DevTools HTTP endpoint (where the page's
/// title can be read while it runs).
struct OpenPage {
    _proc: Proc,
    _profile: tempfile::TempDir,
    devtools: String,
}

impl OpenPage {
    fn open(bin: &Path, url: &str) -> OpenPage {
        let profile = tempfile::tempdir().unwrap();
        let data = profile.path().join("profile");
        let mut cmd = Command::new(bin);
        cmd.args(CHROMIUM_FLAGS)
            .arg(format!("--user-data-dir={}", data.display()))
            .arg("--window-size=1280,1000")
            .arg("--remote-debugging-port=0")
            .arg(url)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(profile.path().join("stderr")).unwrap());
        let mut proc = Proc(cmd.spawn().unwrap());
        let port_file = data.join("DevToolsActivePort");
        let mut port = String::new();
        wait_for(Duration::from_secs(20), "chromium's DevTools port", || {
            if let Some(s) = proc.0.try_wait().unwrap() {
                panic!(
                    "chromium exited ({s:?}): {}",
                    tail(&profile.path().join("stderr"))
                );
            }
            port = std::fs::read_to_string(&port_file)
                .unwrap_or_default()
                .lines()
                .next()
                .unwrap_or_default()
                .to_owned();
            !port.is_empty()
        });
        OpenPage {
            _proc: proc,
            _profile: profile,
            devtools: format!("127.0.0.1:{port}"),
        }
    }

    /// The titles of the open pages (DevTools keeps the connection open: read by length).
    fn titles(&self) -> Vec<String> {
        let mut s = TcpStream::connect(&self.devtools).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
        write!(
            s,
            "GET /json/list HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n",
            self.devtools
        )
        .unwrap();
        let mut r = BufReader::new(s);
        let mut len = 0;
        loop {
            let mut line = String::new();
            r.read_line(&mut line).unwrap();
            let line = line.trim_end().to_lowercase();
            if line.is_empty() {
                break;
            }
            if let Some(v) = line.strip_prefix("content-length:") {
                len = v.trim().parse().unwrap();
            }
        }
        let mut body = vec![0; len];
        r.read_exact(&mut body).unwrap();
        let v: Value = serde_json::from_slice(&body).unwrap();
        v.as_array()
            .cloned()
            .unwrap_or_default()
            .iter()
            .filter(|t| t["type"] == "page")
            .filter_map(|t| t["title"].as_str().map(str::to_owned))
            .collect()
    }
}

/// The step in a page title `step N · running · …`.
fn title_step(title: &str) -> Option<u64> {
    title.strip_prefix("step ")?.split(' ').next()?.parse().ok()
}

#[test]
fn episode_page_follows_a_live_episode_and_shows_a_finished_one_from_the_store() {
    let chrome = chromium();
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(
        dir.path(),
        &[],
        &small(0.05),
        &[],
        &dir.path().join("daemon.log"),
    );
    let run = submit(&d.addr, r#"{"episodes":1,"parallel":1,"seed":1}"#);
    let ep = 0;
    let page_url = format!("http://{}/runs/{run}/episodes/{ep}", d.addr);

    // A running episode with a view, a frontier picture and a decision.
    let mut first = Value::Null;
    wait_for(
        Duration::from_secs(60),
        "a live sight with a view, frontier pictures and a decision",
        || {
            let (status, v) = sight(&d.addr, &run, ep);
            let ready = status == 200
                && v["state"] == "running"
                && v["view_url"].is_string()
                && v["decision"].is_object()
                && v["frontiers"]
                    .as_array()
                    .is_some_and(|f| f.iter().any(|f| f["image_url"].is_string()));
            if ready {
                first = v;
            }
            ready
        },
    );
    // Its pictures are served live.
    let view_url = first["view_url"].as_str().unwrap();
    assert!(
        view_url.starts_with(&format!("/api/runs/{run}/episodes/{ep}/sight/view.jpg")),
        "{first}"
    );
    let frontier_url = first["frontiers"]
        .as_array()
        .unwrap()
        .iter()
        .find_map(|f| f["image_url"].as_str())
        .unwrap();
    for url in [view_url, frontier_url] {
        let (status, body) = http(&d.addr, "GET", url, None);
        assert_eq!(status, 200, "GET {url}: {}", String::from_utf8_lossy(&body));
        let img = image::load_from_memory_with_format(&body, image::ImageFormat::Jpeg)
            .unwrap_or_else(|e| panic!("GET {url} is no JPEG: {e}"));
        assert!(img.width() >= 16 && img.height() >= 16, "{url}");
    }
    let decision_url = first["decision"]["image_urls"][0].as_str().unwrap();
    let (status, body) = http(&d.addr, "GET", decision_url, None);
    assert_eq!(status, 200, "GET {decision_url}");
    image::load_from_memory(&body).unwrap_or_else(|e| panic!("GET {decision_url}: {e}"));
    // The dashboard links the running episode to its page.
    let (status, dash) = http(&d.addr, "GET", "/", None);
    assert_eq!(status, 200);
    assert!(
        String::from_utf8_lossy(&dash).contains(&format!("href=\"/runs/{run}/episodes/{ep}\"")),
        "the dashboard does not link the live episode's page"
    );

    // Every decision the sight JSON shows while the page is dumped, by step.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::<(u64, String)>::new()));
    let poller = {
        let (addr, run, stop, seen) = (d.addr.clone(), run.clone(), stop.clone(), seen.clone());
        std::thread::spawn(move || {
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let (_, v) = sight(&addr, &run, ep);
                if let (Some(step), Some(p)) = (
                    v["decision"]["step"].as_u64(),
                    v["decision"]["prompt"].as_str(),
                ) {
                    let mut s = seen.lock().unwrap();
                    if !s.iter().any(|(a, b)| *a == step && b == p) {
                        s.push((step, p.to_owned()));
                    }
                }
                std::thread::sleep(Duration::from_millis(30));
            }
        })
    };
    std::thread::sleep(Duration::from_millis(100));
    let dom1 = dump(&chrome, &page_url);
    std::thread::sleep(Duration::from_millis(100));
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    poller.join().unwrap();
    let short = |dom: &str| dom.chars().take(3000).collect::<String>();

    let (state1, step1) = dom_status(&dom1);
    assert_eq!(state1, "running", "{}", short(&dom1));
    let view = tag_with_id(&dom1, "view-img").unwrap();
    assert_eq!(
        attr(view, "data-loaded").as_deref(),
        Some("1"),
        "the forward view did not load: {view}"
    );
    let natural = attr(view, "data-natural").unwrap();
    let (w, h) = natural.split_once('x').unwrap();
    assert!(
        w.parse::<u32>().unwrap() >= 16 && h.parse::<u32>().unwrap() >= 16,
        "{view}"
    );
    let cards = dom_frontiers(&dom1);
    assert!(
        !cards.is_empty(),
        "no frontier card with a value: {}",
        short(&dom1)
    );
    let (prompt_step, prompt) = dom_prompt(&dom1).expect("a decision prompt on the page");
    let seen = seen.lock().unwrap().clone();
    assert!(
        seen.iter().any(|(s, p)| *s == prompt_step && *p == prompt),
        "the page's prompt (step {prompt_step}) is none of the sight JSON's decisions at steps {:?}: {}",
        seen.iter().map(|(s, _)| *s).collect::<Vec<_>>(),
        prompt.chars().take(400).collect::<String>()
    );
    assert!(
        prompt.contains("<image 1>") && dom1.contains("class=\"prompt-image\""),
        "the prompt shows no images inline"
    );

    // Left open, the page follows the event stream: its title's step advances.
    let open = OpenPage::open(&chrome, &page_url);
    let mut steps_seen = Vec::new();
    wait_for(
        Duration::from_secs(40),
        "the open page's step to advance",
        || {
            if let Some(s) = open.titles().iter().find_map(|t| title_step(t))
                && steps_seen.last() != Some(&s)
            {
                steps_seen.push(s);
            }
            steps_seen.len() >= 2 && steps_seen.last() > steps_seen.first()
        },
    );
    drop(open);
    // A second dump is of a later step.
    let dom2 = dump(&chrome, &page_url);
    let (state2, step2) = dom_status(&dom2);
    assert!(
        state2 != "running" || step2 > step1,
        "the page was at step {step1}, and is at {step2} ({state2}) later"
    );

    // After the run: the page shows the last recorded step, its view from the store.
    wait_for(Duration::from_secs(120), "the run to finish", || {
        let (_, v) = json(&d.addr, "GET", &format!("/api/runs/{run}"), None);
        v["run"]["status"] == "finished"
    });
    let (status, rec) = sight(&d.addr, &run, ep);
    assert_eq!(status, 200, "{rec}");
    assert_eq!(rec["state"], "recorded", "{rec}");
    let (_, episode) = json(
        &d.addr,
        "GET",
        &format!("/api/runs/{run}/episodes/{ep}"),
        None,
    );
    let last = episode["episode"]["views"]
        .as_array()
        .and_then(|v| v.last().cloned())
        .unwrap_or_else(|| panic!("no step views recorded: {episode}"));
    let hash = last["view"].as_str().unwrap().to_owned();
    assert_eq!(rec["step"], last["step"], "{rec}");
    let dom3 = dump(&chrome, &page_url);
    let (state3, step3) = dom_status(&dom3);
    assert_eq!(state3, "finished", "{}", short(&dom3));
    assert_eq!(Some(step3), last["step"].as_u64());
    assert!(
        dom3.contains(">finished · step "),
        "the page does not say finished"
    );
    let view = tag_with_id(&dom3, "view-img").unwrap();
    let src = attr(view, "src").unwrap();
    assert_eq!(src, format!("/api/runs/{run}/images/{hash}"), "{view}");
    assert_eq!(attr(view, "data-loaded").as_deref(), Some("1"), "{view}");
    let (status, bytes) = http(&d.addr, "GET", &src, None);
    assert_eq!(status, 200, "GET {src}");
    assert_eq!(
        sha256_hex(&bytes),
        hash,
        "GET {src} is not the file it names"
    );
    let last_row = episode["episode"]["subtasks"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|s| s["decisions"].as_array().cloned().unwrap_or_default())
        .last();
    if let Some(row) = last_row {
        let ids: Vec<u64> = row["potentials"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p[0].as_u64().unwrap())
            .collect();
        let shown: Vec<u64> = dom_frontiers(&dom3).iter().map(|(id, _)| *id).collect();
        assert_eq!(
            shown, ids,
            "the finished page's frontiers are not the last potentials"
        );
    }
    let recorded_prompt = dom_prompt(&dom3).map(|(_, p)| p);
    assert_eq!(
        recorded_prompt.as_deref(),
        rec["decision"]["prompt"].as_str(),
        "the finished page's prompt is not the recorded last decision's"
    );

    // Bad and unknown ids get clear JSON errors.
    let err = |path: &str, want: u16, names: &str| {
        let (status, v) = json(&d.addr, "GET", path, None);
        assert_eq!(status, want, "GET {path}: {v}");
        let msg = v["error"]
            .as_str()
            .unwrap_or_else(|| panic!("GET {path}: {v}"));
        assert!(msg.contains(names), "GET {path}: {msg}");
    };
    let unknown = "ab".repeat(32);
    err(&format!("/api/runs/{run}/images/{unknown}"), 404, &unknown);
    for bad in [
        "abc".to_owned(),
        hash.to_uppercase(),
        format!("{hash}0"),
        format!("{}g", &hash[..63]),
    ] {
        err(
            &format!("/api/runs/{run}/images/{bad}"),
            400,
            "64 lowercase hex",
        );
    }
    err(&format!("/api/runs/a.b/images/{hash}"), 400, "run id");
    err(&format!("/api/runs/nope/images/{hash}"), 404, "nope");
    err(
        &format!("/api/runs/{run}/episodes/7/sight"),
        404,
        "episode 7",
    );
    err(&format!("/api/runs/{run}/episodes/x/sight"), 400, "path");
    err(
        &format!("/api/runs/{run}/episodes/0/sight/view.jpg"),
        404,
        "not running",
    );
    err(
        &format!("/api/runs/{run}/episodes/0/sight/frontier/x.jpg"),
        400,
        "path",
    );
    err(
        &format!("/api/runs/{run}/episodes/0/sight/decision/0.jpg"),
        400,
        "from 1",
    );
    err("/runs/nope/episodes/0", 404, "nope");
    err("/runs/a.b/episodes/0", 400, "run id");
    eprintln!(
        "episode page: live at steps {step1} → {step2} (open page saw {steps_seen:?}), \
         {} frontier cards, prompt of step {prompt_step}; finished at step {step3}",
        cards.len()
    );
}

#[test]
fn episode_routes_need_the_token_like_every_route() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(
        dir.path(),
        &[],
        &small(0.0005),
        &[("SCOPE_DAEMON_TOKEN", "tok-episode")],
        &dir.path().join("daemon.log"),
    );
    let hash = "ab".repeat(32);
    for path in [
        "/runs/r1/episodes/0".to_owned(),
        "/api/runs/r1/episodes/0/sight".to_owned(),
        "/api/runs/r1/episodes/0/sight/view.jpg".to_owned(),
        "/api/runs/r1/episodes/0/sight/frontier/1.jpg".to_owned(),
        "/api/runs/r1/episodes/0/sight/decision/1.jpg".to_owned(),
        format!("/api/runs/r1/images/{hash}"),
    ] {
        let (status, v) = json(&d.addr, "GET", &path, None);
        assert_eq!(status, 401, "GET {path} without the token: {v}");
        let with = format!("{path}?access_token=tok-episode");
        let (status, v) = json(&d.addr, "GET", &with, None);
        assert_eq!(status, 404, "GET {with}: {v}");
    }
}

/// Files under `dir`, recursively.
fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(files_under(&p));
        } else {
            out.push(p);
        }
    }
    out
}

fn contains(hay: &[u8], needle: &[u8]) -> bool {
    hay.windows(needle.len()).any(|w| w == needle)
}

#[test]
fn the_vlm_api_key_never_reaches_logs_traces_the_store_or_responses() {
    let work = tempfile::tempdir().unwrap();
    let store_dir = work.path().join("store");
    std::fs::create_dir(&store_dir).unwrap();
    let log = work.path().join("daemon.log");
    let trace = work.path().join("trace.json");

    // The surrogate VLM behind an OpenAI-compatible endpoint.
    let port = free_port();
    let sim_addr = format!("127.0.0.1:{port}");
    let sim_log = work.path().join("vlm-sim.log");
    let mut sim = Command::new(BIN);
    sim.args(sets(&["vlm.surrogate.time_scale=0.0005"]))
        .args(["vlm-sim", "serve", "--addr", &sim_addr])
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&sim_log).unwrap());
    let mut sim = Proc(sim.spawn().unwrap());
    wait_for(Duration::from_secs(20), "vlm-sim to listen", || {
        if let Some(s) = sim.0.try_wait().unwrap() {
            panic!("vlm-sim exited ({s:?}): {}", tail(&sim_log));
        }
        TcpStream::connect(&sim_addr).is_ok()
    });

    let mut args = small(0.0005);
    args.extend(sets(&[
        r#"vlm.openai.api_key_env="SCOPE_LEAK_TEST_KEY""#,
        &format!(r#"vlm.openai.base_url="http://{sim_addr}/v1""#),
        "vlm.openai.send_grounding=true",
    ]));
    let global = vec![
        "-vv".to_owned(),
        "--trace-chrome".to_owned(),
        trace.display().to_string(),
    ];
    let mut d = Daemon::start(
        &store_dir,
        &global,
        &args,
        &[("SCOPE_LEAK_TEST_KEY", LEAK_KEY)],
        &log,
    );
    // The live event stream, from before the run until the daemon exits: scanned like the rest.
    let sse = {
        let mut s = TcpStream::connect(&d.addr).unwrap();
        write!(
            s,
            "GET /api/events HTTP/1.1\r\nHost: {}\r\nAccept: text/event-stream\r\n\r\n",
            d.addr
        )
        .unwrap();
        let got = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let sink = got.clone();
        let reader = std::thread::spawn(move || {
            let mut buf = [0u8; 8192];
            while let Ok(n) = s.read(&mut buf) {
                if n == 0 {
                    break;
                }
                sink.lock().unwrap().extend_from_slice(&buf[..n]);
            }
        });
        (got, reader)
    };
    std::thread::sleep(Duration::from_millis(300));
    let id = submit(&d.addr, r#"{"episodes":1,"vlm":"openai"}"#);
    let mut bodies: Vec<(String, Vec<u8>)> = Vec::new();
    let mut polled_live = false;
    let mut polled_sight = false;
    wait_for(Duration::from_secs(120), "the openai run to finish", || {
        let (status, v) = json(&d.addr, "GET", &format!("/api/runs/{id}"), None);
        assert_eq!(status, 200, "{v}");
        if !polled_live && v["run"]["status"] == "running" {
            // Responses while the run is in flight, too.
            for path in ["/api/live".to_owned(), format!("/api/runs/{id}/episodes/0")] {
                let (_, b) = http(&d.addr, "GET", &path, None);
                bodies.push((format!("{path} (running)"), b));
            }
            polled_live = true;
        }
        if !polled_sight {
            // The episode page, its sight and every live picture it names.
            let (status, b) = http(
                &d.addr,
                "GET",
                &format!("/api/runs/{id}/episodes/0/sight"),
                None,
            );
            let live: Value = serde_json::from_slice(&b).unwrap_or_default();
            if status == 200 && live["state"] == "running" {
                let (_, page) = http(&d.addr, "GET", &format!("/runs/{id}/episodes/0"), None);
                bodies.push(("the episode page (running)".to_owned(), page));
                for url in sight_urls(&live) {
                    let (_, img) = http(&d.addr, "GET", &url, None);
                    bodies.push((format!("{url} (running)"), img));
                }
                bodies.push(("the sight JSON (running)".to_owned(), b));
                polled_sight = true;
            }
        }
        let s = v["run"]["status"].as_str().unwrap_or_default();
        assert!(
            s != "failed" && s != "cancelled",
            "the openai run ended {s}: {v}; log: {}",
            tail(&log)
        );
        s == "finished"
    });

    for path in [
        "/api/runs".to_owned(),
        format!("/api/runs/{id}"),
        format!("/api/runs/{id}/episodes"),
        format!("/api/runs/{id}/episodes/0"),
        "/api/live".to_owned(),
        "/metrics".to_owned(),
        "/".to_owned(),
        "/openapi.json".to_owned(),
        "/healthz".to_owned(),
    ] {
        let (status, b) = http(&d.addr, "GET", &path, None);
        assert_eq!(
            status,
            200,
            "GET {path}: {}",
            String::from_utf8_lossy(&b[..b.len().min(400)])
        );
        bodies.push((path, b));
    }

    // The finished episode's page, its sight and every stored image the sight names.
    for path in [
        format!("/runs/{id}/episodes/0"),
        format!("/api/runs/{id}/episodes/0/sight"),
    ] {
        let (status, b) = http(&d.addr, "GET", &path, None);
        assert_eq!(status, 200, "GET {path}: {}", String::from_utf8_lossy(&b));
        bodies.push((path, b));
    }
    let recorded: Value = serde_json::from_slice(body_of(
        &bodies,
        &format!("/api/runs/{id}/episodes/0/sight"),
    ))
    .unwrap();
    assert_eq!(recorded["state"], "recorded", "{recorded}");
    let urls = sight_urls(&recorded);
    assert!(
        urls.iter().any(|u| u.contains("/images/")),
        "the recorded sight names no stored image: {recorded}"
    );
    for url in urls {
        let (status, b) = http(&d.addr, "GET", &url, None);
        assert_eq!(
            status,
            200,
            "GET {url}: {}",
            String::from_utf8_lossy(&b[..b.len().min(400)])
        );
        bodies.push((url, b));
    }

    // The run really went through the openai client to vlm-sim.
    let body = |path: &str| -> &[u8] { &bodies.iter().find(|(p, _)| p == path).unwrap().1 };
    let run: Value = serde_json::from_slice(body(&format!("/api/runs/{id}"))).unwrap();
    let config_toml = run["config_toml"].as_str().unwrap_or_default();
    assert!(
        config_toml
            .lines()
            .any(|l| l.trim().replace(' ', "") == r#"backend="openai""#),
        "the run's config is not the openai backend: {config_toml}"
    );
    assert!(
        config_toml.contains(&format!("http://{sim_addr}/v1")),
        "the run's config does not point at vlm-sim"
    );
    let ep: Value = serde_json::from_slice(body(&format!("/api/runs/{id}/episodes/0"))).unwrap();
    let transcript = ep["transcript"].as_array().cloned().unwrap_or_default();
    assert!(
        !transcript.is_empty(),
        "the openai episode has no VLM transcript: {ep}"
    );
    let metrics = String::from_utf8_lossy(body("/metrics")).into_owned();
    assert!(
        metrics
            .lines()
            .filter(|l| l.starts_with("scope_vlm_calls_total"))
            .any(|l| l.rsplit(' ').next().and_then(|v| v.parse::<f64>().ok()) > Some(0.0)),
        "no VLM calls counted in /metrics"
    );

    let st = d.sigterm_and_wait(Duration::from_secs(60));
    assert!(st.success(), "SIGTERM exit: {st:?}; log: {}", tail(&log));
    drop(sim);
    // The daemon is gone, so the stream has ended; it carried the run's live events.
    let _ = sse.1.join();
    let events = sse.0.lock().unwrap().clone();
    let events_text = String::from_utf8_lossy(&events);
    assert!(
        events_text.contains("event: step") && events_text.contains("event: run_status"),
        "the SSE stream carried the run's events: {}",
        &events_text[..events_text.len().min(400)]
    );
    bodies.push(("/api/events (SSE, the whole run)".to_owned(), events));

    // Debug logging and the trace were really on, so their silence means something.
    let log_text = std::fs::read_to_string(&log).unwrap();
    assert!(
        log_text.contains("DEBUG"),
        "-vv produced no debug lines: {}",
        tail(&log)
    );
    let trace_bytes = std::fs::read(&trace).unwrap();
    assert!(
        trace_bytes.len() > 100,
        "the Chrome trace is nearly empty ({} bytes)",
        trace_bytes.len()
    );
    let store_files = files_under(&store_dir);
    assert!(
        store_files.iter().any(|p| p.ends_with("daemon.db")),
        "{store_files:?}"
    );

    let key = LEAK_KEY.as_bytes();
    let mut leaks = Vec::new();
    for f in [log.clone(), trace.clone()].into_iter().chain(store_files) {
        let bytes = std::fs::read(&f).unwrap();
        if contains(&bytes, key) {
            leaks.push(f.display().to_string());
        }
    }
    for (path, b) in &bodies {
        if contains(b, key) {
            leaks.push(format!("response of GET {path}"));
        }
    }
    assert!(leaks.is_empty(), "the API key leaked into {leaks:?}");
    assert!(
        polled_sight,
        "the episode's live sight was never seen while it ran"
    );
    eprintln!(
        "key-leak: {} responses scanned, the episode's sight seen live: {polled_sight}",
        bodies.len()
    );

    // The transcripts themselves: no key and no request header in any prompt or answer.
    let db = store_dir.join("daemon.db");
    let store = scope_eval::store::Store::open(&db).unwrap();
    let exchanges: Vec<_> = store
        .episodes(&id)
        .unwrap()
        .into_iter()
        .flat_map(|e| e.exchanges)
        .collect();
    drop(store);
    assert!(
        exchanges.iter().any(|x| !x.prompt_text.is_empty()),
        "no stored prompt text"
    );
    for x in &exchanges {
        for (field, text) in [
            ("prompt_text", &x.prompt_text),
            ("response_text", &x.response_text),
        ] {
            if let Some(found) = secret_in(text) {
                leaks.push(format!(
                    "vlm_exchanges.{field} of exchange {} ({found})",
                    x.seq
                ));
            }
        }
    }
    // `scope transcript --json` prints them as stored.
    let out = Command::new(BIN)
        .args(["transcript", &id, "0", "--json", "--db"])
        .arg(&db)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "scope transcript: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!out.stdout.is_empty(), "scope transcript printed nothing");
    if let Some(found) = secret_in(&String::from_utf8_lossy(&out.stdout)) {
        leaks.push(format!("the output of scope transcript --json ({found})"));
    }
    if contains(&out.stderr, key) {
        leaks.push("the stderr of scope transcript".to_owned());
    }
    // `scope report` writes a page per episode.
    let report = work.path().join("report");
    let out = Command::new(BIN)
        .args(["report", &id, "--db"])
        .arg(&db)
        .arg("--out")
        .arg(&report)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "scope report: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let pages: Vec<PathBuf> = files_under(&report.join("episodes"))
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "html"))
        .collect();
    assert!(!pages.is_empty(), "scope report wrote no episode page");
    for f in files_under(&report) {
        if contains(&std::fs::read(&f).unwrap(), key) {
            leaks.push(f.display().to_string());
        }
    }
    assert!(
        leaks.is_empty(),
        "the API key or request headers leaked into {leaks:?}"
    );
}

/// The key, or a request header's text, when `text` carries one (case-insensitive).
fn secret_in(text: &str) -> Option<&'static str> {
    let lower = text.to_lowercase();
    [LEAK_KEY, "authorization", "bearer", "content-type:"]
        .into_iter()
        .find(|s| lower.contains(&s.to_lowercase()))
}

/// Every picture URL a sight JSON names: view, map, frontier pictures, decision images.
fn sight_urls(s: &Value) -> Vec<String> {
    let mut out: Vec<String> = [&s["view_url"], &s["map_url"]]
        .into_iter()
        .filter_map(|u| u.as_str().map(str::to_owned))
        .collect();
    for f in s["frontiers"].as_array().into_iter().flatten() {
        out.extend(f["image_url"].as_str().map(str::to_owned));
    }
    for u in s["decision"]["image_urls"].as_array().into_iter().flatten() {
        out.extend(u.as_str().map(str::to_owned));
    }
    out
}

/// The body of a response collected under `path`.
fn body_of<'a>(bodies: &'a [(String, Vec<u8>)], path: &str) -> &'a [u8] {
    &bodies
        .iter()
        .find(|(p, _)| p == path)
        .unwrap_or_else(|| panic!("no response of GET {path}"))
        .1
}
