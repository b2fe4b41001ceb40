//! The episode page in headless Chromium: live (view, frontiers, prompt, following the event
//! stream) and finished (the last recorded step, served from the store); its routes' errors
//! and token.

use super::*;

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
