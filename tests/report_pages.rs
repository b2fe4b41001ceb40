//! The episode pages of `scope report`, end to end: `scope eval --vlm openai` against
//! `scope vlm-sim serve --log-requests`, then `scope report`; the page of the episode must show
//! every exchange the store holds with exactly the prompt text and images the server received,
//! every image inline must decode and hash to its name, and the page must fetch nothing. With
//! `runtime.transcript_images = false` the page still renders and names the images by hash.
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

use scope_eval::store::Store;
use scope_runtime::record::ExchangeRecord;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

mod support;

use support::{Proc, free_port, sets};

const BIN: &str = env!("CARGO_BIN_EXE_scope");

/// Small, quick runs: 96² views, 10 steps per subtask, at most 2 subtasks.
fn small() -> Vec<String> {
    sets(&[
        "agent.image_width=96",
        "agent.image_height=96",
        "map.frontier.snapshot_size_px=96",
        "vlm.surrogate.time_scale=0.0005",
        "runtime.step_budget_min=10",
        "runtime.step_budget_area_factor=0.0",
        "episodes.goat_min_subtasks=1",
        "episodes.goat_max_subtasks=2",
    ])
}

/// `scope vlm-sim serve` on a free loopback port, logging requests to `log`; returns once it
/// accepts connections.
fn vlm_sim(log: &Path, stderr: &Path) -> (Proc, String) {
    let addr = format!("127.0.0.1:{}", free_port());
    let mut p = Proc(
        Command::new(BIN)
            .args(sets(&["vlm.surrogate.time_scale=0.0005"]))
            .args(["vlm-sim", "serve", "--addr", &addr, "--log-requests"])
            .arg(log)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(stderr).unwrap())
            .spawn()
            .unwrap(),
    );
    for _ in 0..400 {
        if let Some(s) = p.0.try_wait().unwrap() {
            panic!(
                "vlm-sim exited ({s:?}): {}",
                std::fs::read_to_string(stderr).unwrap_or_default()
            );
        }
        if std::net::TcpStream::connect(&addr).is_ok() {
            return (p, addr);
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    panic!("vlm-sim never listened on {addr}");
}

fn run(args: &[String]) -> Output {
    let o = Command::new(BIN)
        .args(args)
        .env_remove("RUST_LOG")
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "scope {args:?} failed ({:?}):\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// What a run left: the store's exchanges of episode 0, the episode page and the
/// report directory.
struct Reported {
    exchanges: Vec<ExchangeRecord>,
    page: String,
    report: PathBuf,
}

/// `scope eval --episodes 1 [extra]` into `dir`, then `scope report`.
fn eval_and_report(dir: &Path, extra: &[String]) -> Reported {
    let (out, db, report) = (dir.join("out"), dir.join("s.db"), dir.join("report"));
    let mut args: Vec<String> = ["eval", "--episodes", "1", "--out"]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
    args.push(out.display().to_string());
    args.push("--db".into());
    args.push(db.display().to_string());
    args.extend(small());
    args.extend_from_slice(extra);
    run(&args);
    let store = Store::open(&db).unwrap();
    let runs = store.list_runs().unwrap();
    assert_eq!(runs.len(), 1);
    let run_id = runs[0].run_id.clone();
    let exchanges = store.exchanges(&run_id, 0).unwrap();
    let o = run(&[
        "report".into(),
        run_id.clone(),
        "--db".into(),
        db.display().to_string(),
        "--out".into(),
        report.display().to_string(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    let pages = report.join("episodes");
    assert!(
        stdout.contains(&format!("episode pages: {}", pages.display())),
        "the CLI names the pages' directory:\n{stdout}"
    );
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    assert!(
        md.contains("## Episode pages") && md.contains("](episodes/0.html)"),
        "report.md links the page:\n{md}"
    );
    let page = std::fs::read_to_string(pages.join("0.html")).unwrap();
    Reported {
        exchanges,
        page,
        report,
    }
}

/// The value of attribute `name` in the start tag `tag` (un-escaped), if present.
fn attr(tag: &str, name: &str) -> Option<String> {
    let key = format!(" {name}=\"");
    let s = tag.find(&key)? + key.len();
    let e = s + tag[s..].find('"')?;
    Some(unescape(&tag[s..e]))
}

/// HTML text un-escaped: the named entities the page uses and decimal references.
fn unescape(s: &str) -> String {
    assert!(!s.contains('<'), "markup left in text: {s:.200}");
    let mut out = String::with_capacity(s.len());
    let mut rest = s;
    while let Some(at) = rest.find('&') {
        out.push_str(&rest[..at]);
        let semi = at + rest[at..].find(';').unwrap();
        out.push(match &rest[at + 1..semi] {
            "amp" => '&',
            "lt" => '<',
            "gt" => '>',
            "quot" => '"',
            n => {
                let code = n
                    .strip_prefix('#')
                    .unwrap_or_else(|| panic!("entity &{n};"));
                char::from_u32(code.parse().unwrap()).unwrap()
            }
        });
        rest = &rest[semi + 1..];
    }
    out.push_str(rest);
    out
}

/// The prompt text and image hashes of exchange `seq` as the page shows them: each
/// `<span class="im">` element replaced by its placeholder, the rest un-escaped.
fn page_prompt(page: &str, seq: u32) -> (String, Vec<String>) {
    let open = format!("<pre class=\"prompt\" data-seq=\"{seq}\">");
    assert_eq!(
        page.matches(&open).count(),
        1,
        "one prompt block for seq {seq}"
    );
    // HTML drops the newline right after `<pre>`; the page always writes one.
    let start = page.find(&open).unwrap() + open.len();
    assert_eq!(&page[start..start + 1], "\n");
    let end = start + page[start..].find("</pre>").unwrap();
    let mut body = &page[start + 1..end];
    let (mut text, mut hashes) = (String::new(), Vec::new());
    while let Some(at) = body.find("<span class=\"im\"") {
        text.push_str(&unescape(&body[..at]));
        let close = at + body[at..].find("</span>").unwrap();
        let el = &body[at..close];
        let tag_end = el.find('>').unwrap();
        let n: usize = attr(&el[..tag_end], "data-n").unwrap().parse().unwrap();
        text.push_str(&format!("<image {n}>"));
        hashes.push(attr(&el[..tag_end], "data-hash").unwrap());
        body = &body[close + "</span>".len()..];
    }
    text.push_str(&unescape(body));
    (text, hashes)
}

/// Every `<img ...>` start tag of the page.
fn img_tags(page: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut rest = page;
    while let Some(at) = rest.find("<img ") {
        let end = at + rest[at..].find('>').unwrap();
        out.push(&rest[at..=end]);
        rest = &rest[end..];
    }
    out
}

/// SHA-256 (hex) of `bytes`, as the store names images.
fn sha256_hex(bytes: Vec<u8>) -> String {
    // `EncodedImage` hashes the file it is given (the type does not enter the hash).
    scope_vlm::encode::EncodedImage::from_file("application/octet-stream", bytes).hash()
}

/// Nothing on the page is fetched: no URL, no external script.
fn assert_self_contained(page: &str) {
    for bad in [
        "http://",
        "https://",
        "<script src",
        "<link",
        "@import",
        "src=\"//",
    ] {
        assert!(!page.contains(bad), "the page contains `{bad}`");
    }
}

/// The start tag and the whole block of exchange `seq`.
fn exchange_block(page: &str, seq: u32) -> (&str, &str) {
    let at = page
        .find(&format!(" data-seq=\"{seq}\" data-kind=\""))
        .unwrap_or_else(|| panic!("exchange block {seq}"));
    let start = page[..at].rfind("<details").unwrap();
    let tag_end = at + page[at..].find('>').unwrap();
    let end = at + page[at..].find("</details>").unwrap();
    (&page[start..=tag_end], &page[start..end])
}

/// Every exchange the store holds is on the page with its exact prompt text and image hashes.
fn assert_exchanges_on_page(page: &str, exchanges: &[ExchangeRecord]) {
    assert_eq!(
        page.matches("<details class=\"exchange").count(),
        exchanges.len(),
        "one block per exchange"
    );
    for x in exchanges {
        let (text, hashes) = page_prompt(page, x.seq);
        assert_eq!(text, x.prompt_text, "prompt of exchange {}", x.seq);
        assert_eq!(hashes, x.image_hashes, "images of exchange {}", x.seq);
        let (tag, block) = exchange_block(page, x.seq);
        assert_eq!(attr(tag, "data-kind").as_deref(), Some(x.kind.as_str()));
        assert!(block.contains(&x.request_hash), "request hash {}", x.seq);
        assert!(block.contains(&x.status), "status {}", x.seq);
    }
}

#[test]
fn episode_pages_show_exactly_what_the_vlm_server_received() {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("requests.jsonl");
    let (sim, addr) = vlm_sim(&log, &tmp.path().join("vlm-sim.log"));
    let r = eval_and_report(
        tmp.path(),
        &[
            vec!["--vlm".to_owned(), "openai".to_owned()],
            sets(&[
                &format!(r#"vlm.openai.base_url="http://{addr}/v1""#),
                "vlm.openai.send_grounding=true",
                r#"vlm.openai.model="scope-surrogate""#,
            ]),
        ]
        .concat(),
    );
    drop(sim);
    let page = &r.page;
    let xs = &r.exchanges;
    assert!(xs.len() > 3, "the episode made VLM calls: {}", xs.len());
    assert!(xs.iter().any(|x| !x.image_hashes.is_empty()));
    assert_self_contained(page);
    assert_exchanges_on_page(page, xs);

    // What the server logged, as a multiset of (prompt, image hashes): requests of one step run
    // concurrently, so only the multiset is comparable with the page's.
    let mut logged: BTreeMap<(String, Vec<String>), usize> = BTreeMap::new();
    let mut logged_kinds: BTreeMap<String, usize> = BTreeMap::new();
    for line in std::fs::read_to_string(&log).unwrap().lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let hashes = v["image_hashes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|h| h.as_str().unwrap().to_owned())
            .collect();
        *logged
            .entry((v["prompt"].as_str().unwrap().to_owned(), hashes))
            .or_default() += 1;
        *logged_kinds
            .entry(v["kind"].as_str().unwrap().to_owned())
            .or_default() += 1;
    }
    let mut shown: BTreeMap<(String, Vec<String>), usize> = BTreeMap::new();
    let mut shown_kinds: BTreeMap<String, usize> = BTreeMap::new();
    for x in xs {
        *shown.entry(page_prompt(page, x.seq)).or_default() += 1;
        let (tag, _) = exchange_block(page, x.seq);
        *shown_kinds
            .entry(attr(tag, "data-kind").unwrap())
            .or_default() += 1;
    }
    assert_eq!(shown_kinds, logged_kinds, "calls by kind: page vs server");
    assert_eq!(shown.len(), logged.len());
    assert!(
        shown == logged,
        "the page's prompts are exactly what the server received"
    );

    // Every image shown decodes to a JPEG or PNG whose SHA-256 is its name; every later
    // occurrence points at a first one of the same image.
    let tags = img_tags(page);
    let mut first: BTreeMap<String, String> = BTreeMap::new();
    for t in &tags {
        let hash = attr(t, "data-hash").unwrap();
        let Some(src) = attr(t, "src") else {
            continue;
        };
        let (mime, bytes) = scope_vlm::encode::decode_data_url(&src).unwrap();
        let format = image::guess_format(&bytes).unwrap();
        match mime.as_str() {
            "image/jpeg" => assert_eq!(format, image::ImageFormat::Jpeg),
            "image/png" => assert_eq!(format, image::ImageFormat::Png),
            other => panic!("unexpected image type {other}"),
        }
        let img = image::load_from_memory(&bytes).unwrap();
        assert!(img.width() > 0 && img.height() > 0);
        assert_eq!(
            sha256_hex(bytes),
            hash,
            "an inlined image hashes to its name"
        );
        let id = attr(t, "id").unwrap();
        assert!(
            first.insert(id, hash).is_none(),
            "each image is inlined once"
        );
    }
    assert!(!first.is_empty(), "images are inlined");
    for t in &tags {
        if let Some(same) = attr(t, "data-same-as") {
            assert_eq!(first.get(&same), attr(t, "data-hash").as_ref(), "{t}");
        }
    }
    // Every image an exchange sent is on the page (inlined once), and the step views too.
    for x in xs {
        for h in &x.image_hashes {
            assert!(first.contains_key(&format!("img-{h}")), "image {h} inlined");
        }
    }
    assert!(page.contains("forward view") && page.contains("<h3>Step 0</h3>"));
    let size = std::fs::metadata(r.report.join("episodes/0.html"))
        .unwrap()
        .len();
    eprintln!(
        "episode page: {size} bytes, {} exchanges, {} distinct images",
        xs.len(),
        first.len()
    );
}

#[test]
fn without_stored_images_the_page_still_names_them_by_hash() {
    let tmp = tempfile::tempdir().unwrap();
    let r = eval_and_report(tmp.path(), &sets(&["runtime.transcript_images=false"]));
    let page = &r.page;
    let xs = &r.exchanges;
    assert!(xs.iter().any(|x| !x.image_hashes.is_empty()));
    assert_self_contained(page);
    assert_exchanges_on_page(page, xs);
    assert!(!page.contains("<img"), "no image was stored, none is shown");
    assert!(page.contains("image not stored"));
    for x in xs {
        for (n, h) in x.image_hashes.iter().enumerate() {
            assert!(page.contains(h.as_str()), "hash {h} listed");
            assert!(
                page.contains(&format!("image {} · {}", n + 1, &h[..12])),
                "caption of image {} of exchange {}",
                n + 1,
                x.seq
            );
        }
    }
}
