//! Tests of the episode pages.

use super::*;
use scope_runtime::record::SubtaskEnd;
use scope_runtime::record::VlmUsage;
use scope_runtime::spec::{Benchmark, GoalKindTag};

/// The prompt text and image hashes of exchange `seq` as a reader of the page gets them.
fn extract(html: &str, seq: u32) -> (String, Vec<String>) {
    let open = format!("<pre class=\"prompt\" data-seq=\"{seq}\">\n");
    let start = html.find(&open).unwrap() + open.len();
    let end = start + html[start..].find("</pre>").unwrap();
    let mut body = &html[start..end];
    let (mut text, mut hashes) = (String::new(), Vec::new());
    while let Some(at) = body.find("<span class=\"im\"") {
        text.push_str(&unescape(&body[..at]));
        let close = at + body[at..].find("</span>").unwrap();
        let el = &body[at..close];
        let n: usize = attr_of(el, "data-n").parse().unwrap();
        text.push_str(&format!("<image {n}>"));
        hashes.push(attr_of(el, "data-hash"));
        body = &body[close + "</span>".len()..];
    }
    text.push_str(&unescape(body));
    (text, hashes)
}

fn attr_of(el: &str, name: &str) -> String {
    let key = format!("{name}=\"");
    let s = el.find(&key).unwrap() + key.len();
    let e = s + el[s..].find('"').unwrap();
    unescape(&el[s..e])
}

fn unescape(s: &str) -> String {
    assert!(!s.contains('<'), "markup left in text: {s}");
    let mut out = String::new();
    let mut rest = s;
    while let Some(at) = rest.find('&') {
        out.push_str(&rest[..at]);
        let semi = at + rest[at..].find(';').unwrap();
        let ent = &rest[at + 1..semi];
        out.push(match ent {
            "amp" => '&',
            "lt" => '<',
            "gt" => '>',
            "quot" => '"',
            n => char::from_u32(n.strip_prefix('#').unwrap().parse().unwrap()).unwrap(),
        });
        rest = &rest[semi + 1..];
    }
    out.push_str(rest);
    out
}

fn exchange(seq: u32, step: u32, prompt: &str, hashes: &[&str]) -> ExchangeRecord {
    ExchangeRecord {
        seq,
        subtask: 0,
        step,
        call: format!("potential f{seq} #1"),
        kind: "potential".into(),
        latency_s: 0.25,
        prompt_tokens: 100,
        completion_tokens: 7,
        status: "ok".into(),
        response_text: "<answer value=\"3\"> & 'so' on".into(),
        prompt_text: prompt.into(),
        image_hashes: hashes.iter().map(|h| (*h).to_owned()).collect(),
        request_hash: "ab".repeat(32),
    }
}

fn episode() -> EpisodeRecord {
    let sub = SubtaskRecord {
        episode_index: 3,
        episode_id: "ep-3".into(),
        scene: "gen-7".into(),
        subtask: 0,
        goal_type: GoalKindTag::Object,
        goal: "bed <king>".into(),
        success: Some(true),
        spl: Some(0.5),
        d_gt_m: Some(2.0),
        final_distance_m: Some(0.4),
        path_m: 4.0,
        steps: 2,
        budget: 10,
        end: SubtaskEnd::Reached,
        chosen_instance: Some(4),
        chosen_correct: Some(true),
        final_confidence: Some(80.0),
        forced: false,
        answer: None,
        reference_answer: None,
        trajectory: vec![[0.0; 3]],
        decisions: vec![DecisionRow {
            step: 1,
            attempt: 1,
            choice: "frontier 2".into(),
            confidence: Some(70.0),
            verdict: Some("confirm".into()),
            reason: "it <looks> right".into(),
            potentials: vec![(1, 0.25), (2, 0.75)],
        }],
        vlm: VlmUsage::default(),
        agent_map_png: None,
    };
    let h = |c: char| c.to_string().repeat(64);
    EpisodeRecord {
        index: 3,
        id: "ep-3".into(),
        scene: "gen-7".into(),
        benchmark: Benchmark::Goat,
        status: EpisodeStatus::Finished,
        subtasks: vec![sub],
        steps: 2,
        wall_s: 1.0,
        map_bytes: 0,
        exchanges: vec![
            exchange(
                1,
                1,
                "\nSee <image 1> & <image 2> then \"<image 1>\" http://x\r\n",
                &[&h('a'), &h('b')],
            ),
            exchange(0, 0, "plain <b>bold</b> <image 1>", &[&h('a')]),
            exchange(2, 9, "after the end <image 1>", &[&h('c')]),
            exchange(3, 1, "no images, literal <image 1>", &[]),
        ],
        views: vec![
            StepView {
                subtask: 0,
                step: 0,
                position: [0.0; 3],
                yaw_rad: 0.0,
                view: Some(h('a')),
                map: None,
            },
            StepView {
                subtask: 0,
                step: 1,
                position: [1.0; 3],
                yaw_rad: 1.0,
                view: Some(h('d')),
                map: Some(h('b')),
            },
        ],
        images: Vec::new(),
    }
}

fn store_of(hashes: &[char]) -> HashMap<String, StoredImage> {
    hashes
        .iter()
        .map(|c| {
            (
                c.to_string().repeat(64),
                StoredImage {
                    mime: "image/jpeg".into(),
                    data: vec![*c as u8, 0, 255, 1],
                },
            )
        })
        .collect()
}

#[test]
fn episode_page_prompts_round_trip_exactly_with_their_image_hashes() {
    let ep = episode();
    let store = store_of(&['a', 'b', 'c', 'd']);
    let mut asked = Vec::new();
    let html = render_episode_page("run-1", &ep, |h: &str| {
        asked.push(h.to_owned());
        Ok::<_, std::convert::Infallible>(store.get(h).cloned())
    })
    .unwrap();
    for x in &ep.exchanges {
        let (text, hashes) = extract(&html, x.seq);
        assert_eq!(text, x.prompt_text, "exchange {}", x.seq);
        assert_eq!(hashes, x.image_hashes, "exchange {}", x.seq);
        assert!(html.contains(&format!("data-seq=\"{}\"", x.seq)));
    }
    // Each distinct image is read and inlined once.
    let distinct: BTreeSet<&String> = asked.iter().collect();
    assert_eq!(distinct.len(), asked.len(), "{asked:?}");
    for c in ['a', 'b', 'c', 'd'] {
        let h = c.to_string().repeat(64);
        assert_eq!(html.matches(&format!("id=\"img-{h}\"")).count(), 1, "{c}");
    }
    assert!(html.contains("data-same-as=\"img-"));
    assert!(html.contains(&format!("image 1 · {}", "a".repeat(12))));
    assert!(!html.contains("http://") && !html.contains("https://"));
    assert!(!html.contains("<script src"));
    assert!(!html.contains("<answer"), "answers are escaped");
    assert!(html.contains("&lt;answer value=&quot;3&quot;&gt; &amp; &#39;so&#39; on"));
    // Organised by step, with the after-the-end exchange last.
    let step1 = html.find("id=\"step-1\"").unwrap();
    let after = html.find("id=\"after-last-step\"").unwrap();
    assert!(html.find("id=\"step-0\"").unwrap() < step1 && step1 < after);
    assert!(html.find("data-seq=\"2\"").unwrap() > after);
    assert!(html.find("data-seq=\"3\"").unwrap() < after);
    assert!(html.find("data-seq=\"1\"").unwrap() < html.find("data-seq=\"3\"").unwrap());
    // Decisions with their potentials, the chosen frontier marked.
    assert!(html.contains(
        "<tr class=\"chosen\"><td class=\"num\">2</td><td class=\"num\">0.750</td></tr>"
    ));
    assert!(html.contains("it &lt;looks&gt; right"));
    assert!(html.contains("Subtask 0 · object · bed &lt;king&gt;"));
}

#[test]
fn images_that_were_not_stored_are_named_by_hash() {
    let ep = episode();
    let html = render_episode_page("run-1", &ep, |_: &str| {
        Ok::<_, std::convert::Infallible>(None)
    })
    .unwrap();
    assert!(!html.contains("<img"));
    assert!(html.contains("image not stored"));
    for x in &ep.exchanges {
        let (text, hashes) = extract(&html, x.seq);
        assert_eq!(text, x.prompt_text);
        assert_eq!(hashes, x.image_hashes);
    }
}

#[test]
fn a_failing_lookup_is_a_typed_error_and_odd_types_are_not_inlined() {
    let ep = episode();
    let e = render_episode_page("r", &ep, |_: &str| Err("disk on fire")).unwrap_err();
    assert!(matches!(&e, PageError::Image { message, .. } if message == "disk on fire"));
    let html = render_episode_page("r", &ep, |_: &str| {
        Ok::<_, std::convert::Infallible>(Some(StoredImage {
            mime: "text/html\"><script>".into(),
            data: vec![1],
        }))
    })
    .unwrap();
    assert!(!html.contains("<img") && !html.contains("text/html"));
    assert!(html.contains("unexpected type"));
}

#[test]
fn pages_are_written_one_per_episode() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = episode();
    let mut b = episode();
    a.index = 0;
    b.index = 1;
    let files = write_episode_pages(&dir.path().join(PAGES_DIR), "r", &[a, b], |_: &str| {
        Ok::<_, std::convert::Infallible>(None)
    })
    .unwrap();
    assert_eq!(
        files,
        vec![
            dir.path().join("episodes/0.html"),
            dir.path().join("episodes/1.html")
        ]
    );
    assert!(
        std::fs::read_to_string(&files[1])
            .unwrap()
            .contains("Episode 1")
    );
}
