//! Transcripts: what the store keeps of every exchange (prompt text with image placeholders,
//! the images once per run by the hash of the encoded file, each step's view and map) agrees
//! with the cassette recorded in the same run, a replay from that cassette reproduces it
//! exactly, `scope transcript` prints it, and `runtime.transcript_images = false` keeps the
//! hashes without the images.

use super::*;
use scope_eval::store::Store;
use scope_runtime::record::ExchangeRecord;
use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, BTreeSet};

fn scope(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_scope"))
        .args(args)
        .env_remove("RUST_LOG")
        .output()
        .expect("the scope binary runs")
}

/// The run's id and its episode 0's exchanges.
fn exchanges(out: &Path) -> (String, Vec<ExchangeRecord>) {
    let store = Store::open(db_of(out)).unwrap();
    let run = store.list_runs().unwrap().remove(0).run_id;
    let xs = store.exchanges(&run, 0).unwrap();
    (run, xs)
}

/// Everything of an exchange that does not depend on the clock.
fn comparable_exchange(x: &ExchangeRecord) -> ExchangeRecord {
    ExchangeRecord {
        latency_s: 0.0,
        ..x.clone()
    }
}

fn hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

#[test]
fn transcripts_agree_with_the_cassette_replay_exactly_and_print() {
    let tmp = tempfile::tempdir().unwrap();
    let cassette = tmp.path().join("cassette.jsonl");
    let cassette_set = format!("vlm.gateway.cassette_path={:?}", cassette.to_str().unwrap());
    let (a, b) = (tmp.path().join("recorded"), tmp.path().join("replayed"));
    let (oa, _) = eval(
        &a,
        &[
            "--episodes",
            "1",
            "--set",
            r#"vlm.gateway.cassette="record""#,
            "--set",
            &cassette_set,
        ],
    );
    ok(&oa);
    let (run, xs) = exchanges(&a);
    assert!(xs.len() > 5, "the episode has exchanges: {}", xs.len());

    // Every exchange names its step and call, and its prompt has one placeholder per image.
    for x in &xs {
        assert!(!x.call.is_empty() && !x.prompt_text.is_empty(), "{x:?}");
        assert_eq!(x.request_hash.len(), 64, "{x:?}");
        for n in 1..=x.image_hashes.len() {
            assert!(
                x.prompt_text.contains(&format!("<image {n}>")),
                "exchange {} has {} images but no <image {n}>",
                x.seq,
                x.image_hashes.len()
            );
        }
        assert!(
            !x.prompt_text
                .contains(&format!("<image {}>", x.image_hashes.len() + 1))
        );
    }
    assert!(
        xs.iter().any(|x| x.image_hashes.len() > 1),
        "decision prompts carry several images"
    );

    // The cassette recorded in the same run holds exactly the exchanges' answers, under their
    // request hashes.
    let mut recorded: BTreeMap<String, (String, String)> = BTreeMap::new();
    for line in std::fs::read_to_string(&cassette).unwrap().lines() {
        let v: Value = serde_json::from_str(line).unwrap();
        recorded.insert(
            v["hash"].as_str().unwrap().to_owned(),
            (
                v["kind"].as_str().unwrap().to_owned(),
                v["response"]["text"].as_str().unwrap().to_owned(),
            ),
        );
    }
    for x in xs.iter().filter(|x| x.status == "ok") {
        let (kind, text) = recorded
            .get(&x.request_hash)
            .unwrap_or_else(|| panic!("exchange {} ({}) is not in the cassette", x.seq, x.call));
        assert_eq!(
            (kind, text),
            (&x.kind, &x.response_text),
            "exchange {}",
            x.seq
        );
    }
    let asked: BTreeSet<&String> = xs.iter().map(|x| &x.request_hash).collect();
    assert_eq!(
        recorded.keys().collect::<BTreeSet<_>>(),
        asked,
        "the cassette holds the run's requests and nothing else"
    );

    // Every image named is stored once, and its bytes hash to its name; so are the views.
    let store = Store::open(db_of(&a)).unwrap();
    let named: BTreeSet<&String> = xs.iter().flat_map(|x| &x.image_hashes).collect();
    for h in &named {
        let img = store
            .image(&run, h)
            .unwrap()
            .unwrap_or_else(|| panic!("image {h} stored"));
        assert_eq!(&hex(&img.data), *h);
        assert_eq!(img.mime, "image/jpeg");
        image::load_from_memory(&img.data).unwrap();
    }
    let views = store.step_views(&run, 0).unwrap();
    let steps: BTreeSet<u32> = xs.iter().map(|x| x.step).collect();
    assert!(
        views.len() >= steps.len(),
        "a view for every step: {}",
        views.len()
    );
    for v in &views {
        for (h, mime) in [(&v.view, "image/jpeg"), (&v.map, "image/png")] {
            let h = h
                .as_ref()
                .unwrap_or_else(|| panic!("step {} stored its images", v.step));
            let img = store.image(&run, h).unwrap().unwrap();
            assert_eq!(
                (hex(&img.data).as_str(), img.mime.as_str()),
                (h.as_str(), mime)
            );
        }
    }
    let size = store.transcript_size(&run).unwrap();
    assert_eq!(size.exchanges as usize, xs.len());
    assert!(
        size.images as usize >= named.len() && size.image_bytes > 0,
        "{size:?}"
    );
    drop(store);

    // Replaying the cassette reproduces the transcript exactly.
    let (ob, _) = eval(
        &b,
        &["--episodes", "1", "--vlm", "replay", "--set", &cassette_set],
    );
    ok(&ob);
    let (_, ys) = exchanges(&b);
    assert_eq!(
        xs.iter().map(comparable_exchange).collect::<Vec<_>>(),
        ys.iter().map(comparable_exchange).collect::<Vec<_>>(),
        "a replay from the cassette gives the same transcript"
    );
    assert_eq!(comparable(&a), comparable(&b), "and the same subtasks");

    // `scope transcript --json`: one line per exchange, the stored fields and image sizes.
    let db = db_of(&a);
    let db = db.to_str().unwrap();
    let o = scope(&["transcript", &run, "0", "--json", "--db", db]);
    let text = ok(&o);
    let lines: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), xs.len());
    for (l, x) in lines.iter().zip(&xs) {
        let back: ExchangeRecord = serde_json::from_value(l.clone()).unwrap();
        assert_eq!(&back, x);
        let images = l["images"].as_array().unwrap();
        assert_eq!(images.len(), x.image_hashes.len());
        for (i, h) in images.iter().zip(&x.image_hashes) {
            assert_eq!(i["hash"].as_str(), Some(h.as_str()));
            assert_eq!(i["mime"].as_str(), Some("image/jpeg"));
            assert!(i["bytes"].as_u64().unwrap() > 0);
        }
    }
    // `--step N` prints exactly that step's exchanges, with their prompts and answers.
    let step = xs
        .iter()
        .find(|x| x.kind.starts_with("decision"))
        .unwrap()
        .step;
    let o = scope(&[
        "transcript",
        &run,
        "0",
        "--step",
        &step.to_string(),
        "--db",
        db,
    ]);
    let text = ok(&o);
    let of_step: Vec<&ExchangeRecord> = xs.iter().filter(|x| x.step == step).collect();
    assert_eq!(text.matches("\n── #").count(), of_step.len(), "{text}");
    for x in of_step {
        assert!(text.contains(&format!(
            "── #{} · subtask {} · step {step} · {}",
            x.seq, x.subtask, x.call
        )));
        let first = x.prompt_text.lines().next().unwrap();
        assert!(text.contains(first), "prompt of #{} shown", x.seq);
    }
    let o = scope(&["transcript", &run, "0", "--step", "99999", "--db", db]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no exchange at step 99999"));
    let o = scope(&["transcript", &run, "7", "--db", db]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no recorded episode 7"));
}

#[test]
fn without_transcript_images_the_hashes_stay_and_no_image_is_stored() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("no-images");
    let (o, _) = eval(
        &out,
        &[
            "--episodes",
            "1",
            "--set",
            "runtime.transcript_images=false",
        ],
    );
    ok(&o);
    let (run, xs) = exchanges(&out);
    let store = Store::open(db_of(&out)).unwrap();
    assert!(
        xs.iter().any(|x| !x.image_hashes.is_empty()),
        "hashes are kept"
    );
    assert!(
        xs.iter().all(|x| x.request_hash.is_empty()),
        "without a cassette no request hash is kept (nothing to key)"
    );
    let size = store.transcript_size(&run).unwrap();
    assert_eq!((size.images, size.image_bytes), (0, 0), "no image stored");
    let views = store.step_views(&run, 0).unwrap();
    assert!(!views.is_empty());
    assert!(views.iter().all(|v| v.view.is_none() && v.map.is_none()));
    let db = db_of(&out);
    let o = scope(&["transcript", &run, "0", "--db", db.to_str().unwrap()]);
    let text = ok(&o);
    assert!(
        text.contains("(not stored)"),
        "{}",
        &text[..text.len().min(2000)]
    );
}
