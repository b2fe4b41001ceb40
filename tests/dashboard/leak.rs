//! The VLM API key and request headers never reach logs, traces, the store, responses or
//! transcripts.

use super::*;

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
