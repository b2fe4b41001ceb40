//! Fuzzing the VLM boundary with arbitrary bytes (issue 13).
//!
//! Checks that no input makes the answer parsers or the surrogate HTTP server panic, and that
//! every rejection says what was wrong:
//!
//! - every public parser of `scope_vlm::parse` (potential, prefilter, GOAT and A-EQA decisions,
//!   validation, judge, blind answer) gets `String::from_utf8_lossy` of arbitrary bytes and
//!   structured near-misses (valid answers with bytes spliced in, truncated, numbers made huge
//!   or odd, unicode inserted, repeated, padded, re-cased); an `Ok` must keep the parser's
//!   promises (indices in range, score in [1, 5], known classes only), an `Err` must carry a
//!   message naming the answer kind or the offending choice and a corrective note;
//! - the surrogate server (`scope vlm-sim serve`, started in process on 127.0.0.1:0) gets
//!   arbitrary bytes, near-miss JSON (valid requests with wrong types, missing and extra keys,
//!   huge numbers, deep nesting, truncations), oversized and mistyped bodies and garbage HTTP on
//!   `/v1/chat/completions`: it must answer 200 or a 4xx whose JSON error message is not empty,
//!   never a 5xx or a dropped connection, and still answer a valid request afterwards;
//! - the same near-miss requests go through `server::request_from_wire` and
//!   `Surrogate::answer` in process, many more of them than over HTTP.
//!
//! Each test prints how many inputs it tried, how many were rejected and accepted, and how long
//! it took.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test fails loudly on a broken setup

use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseError, TestCaseResult, TestRunner};
use scope_core::config::{NoiseProfileKind, SurrogateConfig};
use scope_vlm::parse::{
    EqaChoice, GoatChoice, ParseError, parse_blind_answer, parse_decision_eqa, parse_decision_goat,
    parse_judge, parse_potential, parse_prefilter, parse_validate,
};
use scope_vlm::prompt::{PromptSet, samples};
use scope_vlm::server::{RunningServer, request_from_wire, spawn};
use scope_vlm::surrogate::Surrogate;
use scope_vlm::wire::{
    ChatMessage, ChatRequest, ChatResponse, ContentPart, ErrorBody, ImageUrl, MessageContent,
    ScopeExtension,
};
use scope_vlm::{CallKind, Part, Sampling, VlmRequest};
use serde_json::Value;
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

// ---------------------------------------------------------------------------------------------
// Harness: a proptest runner that counts rejected and accepted inputs per target.

/// Rejected / accepted counts per fuzz target.
#[derive(Default)]
struct Tally(RefCell<BTreeMap<&'static str, (usize, usize)>>);

impl Tally {
    fn rejected(&self, target: &'static str) {
        self.0.borrow_mut().entry(target).or_default().0 += 1;
    }

    fn accepted(&self, target: &'static str) {
        self.0.borrow_mut().entry(target).or_default().1 += 1;
    }

    fn count<T, E>(&self, target: &'static str, r: &Result<T, E>) {
        match r {
            Ok(_) => self.accepted(target),
            Err(_) => self.rejected(target),
        }
    }
}

/// The most one input may take (a debug build on a loaded 2-core machine takes far less).
const CASE_TIME_LIMIT: Duration = Duration::from_secs(5);

/// Runs `check` on `cases` inputs drawn from `strategy` (each within [`CASE_TIME_LIMIT`]) and
/// prints the tally, the time and the slowest input's time.
fn fuzz<S>(name: &str, cases: u32, strategy: S, check: impl Fn(S::Value, &Tally) -> TestCaseResult)
where
    S: Strategy,
    S::Value: Debug,
{
    let tally = Tally::default();
    let start = Instant::now();
    let mut runner = TestRunner::new(Config {
        failure_persistence: None,
        ..Config::with_cases(cases)
    });
    let slowest = std::cell::Cell::new(Duration::ZERO);
    let result = runner.run(&strategy, |v| {
        let t = Instant::now();
        check(v, &tally)?;
        let took = t.elapsed();
        slowest.set(slowest.get().max(took));
        // Proptest shrinks a slow input like any failing one and reports it.
        prop_assert!(
            took <= CASE_TIME_LIMIT,
            "one input took {took:?} (limit {CASE_TIME_LIMIT:?})"
        );
        Ok(())
    });
    let secs = start.elapsed().as_secs_f64();
    let slowest_ms = slowest.get().as_secs_f64() * 1000.0;
    let counts: Vec<String> = tally
        .0
        .borrow()
        .iter()
        .map(|(t, (r, a))| format!("{t}: {r} rejected / {a} accepted"))
        .collect();
    eprintln!(
        "fuzz {name}: {cases} inputs in {secs:.2} s (slowest {slowest_ms:.0} ms); {}",
        counts.join(", ")
    );
    if let Err(e) = result {
        panic!("fuzz {name}: {e:?}");
    }
}

// ---------------------------------------------------------------------------------------------
// Inputs: arbitrary bytes and near-misses of valid answers.

/// Numbers a model might write where a small one belongs.
const ODD_NUMBERS: &[&str] = &[
    "99999999999999999999999999999999",
    "18446744073709551616",
    "4294967296",
    "1e308",
    "1e-320",
    "-3",
    "-0",
    "0",
    "0.0000000000000000000000001",
    "3.",
    ".5",
    "3.5.5",
    "NaN",
    "inf",
    "٣",
    "５",
    "10^9",
    "1,000,000",
    "",
];

/// Characters that change width, direction or case behaviour, or are invisible.
const ODD_UNICODE: &[&str] = &[
    "\u{202E}",
    "\u{200B}",
    "\u{FEFF}",
    "e\u{301}",
    "🛋️",
    "İ",
    "ß",
    "\u{0}",
    "\r",
    "\u{2028}",
    "ﬁ",
    "Ⅻ",
    "\u{10FFFF}",
    "：",
    "＊＊",
];

/// One edit applied to a valid answer.
#[derive(Clone, Debug)]
enum Mutation {
    /// Insert raw bytes at a byte offset (may split a character).
    Splice { at: usize, bytes: Vec<u8> },
    /// Cut the answer at a byte offset.
    Truncate { at: usize },
    /// Replace the `nth` run of digits (or append, when there is none).
    Number { nth: usize, with: &'static str },
    /// Insert text at a character boundary.
    Unicode { at: usize, text: String },
    /// The whole answer `times` times.
    Repeat { times: usize },
    /// Insert `unit` `times` times at a character boundary.
    Pad {
        at: usize,
        unit: &'static str,
        times: usize,
    },
    /// Upper-case everything.
    Upper,
    /// Lower-case everything.
    Lower,
    /// Wrap in markdown or JSON-ish decoration.
    Wrap(&'static str, &'static str),
}

fn boundary(text: &str, at: usize) -> usize {
    let mut i = at % (text.len() + 1);
    while !text.is_char_boundary(i) {
        i -= 1;
    }
    i
}

fn apply(text: &str, m: &Mutation) -> String {
    match m {
        Mutation::Splice { at, bytes } => {
            let mut b = text.as_bytes().to_vec();
            let i = at % (b.len() + 1);
            b.splice(i..i, bytes.iter().copied());
            String::from_utf8_lossy(&b).into_owned()
        }
        Mutation::Truncate { at } => {
            let b = text.as_bytes();
            String::from_utf8_lossy(&b[..at % (b.len() + 1)]).into_owned()
        }
        Mutation::Number { nth, with } => {
            let mut runs = Vec::new();
            let mut start = None;
            for (i, c) in text.char_indices().chain([(text.len(), ' ')]) {
                match (c.is_ascii_digit(), start) {
                    (true, None) => start = Some(i),
                    (false, Some(s)) => {
                        runs.push((s, i));
                        start = None;
                    }
                    _ => {}
                }
            }
            match runs.get(nth % runs.len().max(1)) {
                Some(&(s, e)) => format!("{}{with}{}", &text[..s], &text[e..]),
                None => format!("{text} {with}"),
            }
        }
        Mutation::Unicode { at, text: t } => {
            let i = boundary(text, *at);
            format!("{}{t}{}", &text[..i], &text[i..])
        }
        Mutation::Repeat { times } => text.repeat(*times),
        Mutation::Pad { at, unit, times } => {
            let i = boundary(text, *at);
            format!("{}{}{}", &text[..i], unit.repeat(*times), &text[i..])
        }
        Mutation::Upper => text.to_uppercase(),
        Mutation::Lower => text.to_lowercase(),
        Mutation::Wrap(a, b) => format!("{a}{text}{b}"),
    }
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        3 => (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(at, bytes)| Mutation::Splice { at, bytes }),
        2 => any::<usize>().prop_map(|at| Mutation::Truncate { at }),
        3 => (any::<usize>(), proptest::sample::select(ODD_NUMBERS))
            .prop_map(|(nth, with)| Mutation::Number { nth, with }),
        2 => (
            any::<usize>(),
            prop_oneof![
                proptest::sample::select(ODD_UNICODE).prop_map(str::to_owned),
                "\\PC{1,8}",
            ]
        )
            .prop_map(|(at, text)| Mutation::Unicode { at, text }),
        1 => (2usize..10).prop_map(|times| Mutation::Repeat { times }),
        1 => (
            any::<usize>(),
            proptest::sample::select(&["a", " ", "9", "\n", "*", ":", "Snapshot ", "\u{301}"][..]),
            100usize..2000
        )
            .prop_map(|(at, unit, times)| Mutation::Pad { at, unit, times }),
        1 => Just(Mutation::Upper),
        1 => Just(Mutation::Lower),
        1 => proptest::sample::select(
            &[("**", "**"), ("```\n", "\n```"), ("{\"answer\": \"", "\"}"), ("> ", ""), ("- ", ".")][..]
        )
        .prop_map(|(a, b)| Mutation::Wrap(a, b)),
    ]
}

/// Valid answers of every kind, in the styles real models use.
const ANSWERS: &[&str] = &[
    // potential
    "Semantic richness: High\nExplorability: Medium\nGoal relevance: Low\nScore: 3.5\nReason: a sofa and a doorway.",
    "**Semantic richness:** medium, **Explorability:** high, **Goal relevance:** high | Overall score: 4.2",
    "{\"semantic\": \"High\", \"explorability\": \"Low\", \"goal\": \"Medium\", \"score\": 2.5, \"reason\": \"corridor\"}",
    // prefilter
    "1. sofa\n2. tv\n3. bed",
    "Ranked classes: chair, boxes, kitchen counter",
    "- Kitchen_Counter - most relevant\n- TVs",
    // GOAT decision
    "Snapshot 0, Object 1\nConfidence: 85\nReason: the bed is visible.",
    "**Answer:** Snapshot 1 and Object 0\nConfidence: 0.73",
    "Frontier 2\nConfidence: 40%\nReason: unexplored corridor.",
    "Sure! Based on the images, I choose Frontier 0.",
    // A-EQA decision
    "Snapshot 1\nAnswer: blue\nConfidence: 90",
    "Snapshot 0: the sofa is red\nReason: seen clearly.",
    "Frontier 1\nReason: the kitchen is not seen yet.",
    // validation
    "CONFIRM\nReason: the bed matches the goal.",
    "Verdict: reject - this is not a bed.",
    "I cannot confirm this. REJECT",
    // judge
    "Mark: 4\nReason: close to the reference.",
    "4/5",
    "**5**.",
    // blind answer
    "Answer: In the kitchen",
    "Sure! Here is my guess.\nThe bedroom",
];

/// The context a decision or prefilter parser is called with.
#[derive(Clone, Debug)]
struct Ctx {
    objects_per_snapshot: Vec<usize>,
    n_frontiers: usize,
    top_k: usize,
}

fn ctx() -> impl Strategy<Value = Ctx> {
    (
        proptest::collection::vec(0usize..4, 0..4),
        0usize..5,
        0usize..5,
    )
        .prop_map(|(objects_per_snapshot, n_frontiers, top_k)| Ctx {
            objects_per_snapshot,
            n_frontiers,
            top_k,
        })
}

fn classes() -> Vec<String> {
    [
        "sofa",
        "kitchen_counter",
        "tv",
        "bed",
        "box",
        "chair",
        "tv_stand",
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect()
}

// ---------------------------------------------------------------------------------------------
// Parser checks

/// An `Err` must say what is wrong (naming one of `names`) and how to fix it.
fn check_parse_error(target: &str, text: &str, e: &ParseError, names: &[&str]) -> TestCaseResult {
    prop_assert!(
        !e.message.trim().is_empty(),
        "{target}: empty message for {text:?}"
    );
    prop_assert!(
        !e.note.trim().is_empty(),
        "{target}: empty note for {text:?}"
    );
    prop_assert_eq!(e.to_string(), e.message.clone());
    let lower = e.message.to_lowercase();
    prop_assert!(
        names.iter().any(|n| lower.contains(n)),
        "{}: message {:?} names none of {:?} (input {:?})",
        target,
        e.message,
        names,
        text
    );
    Ok(())
}

fn check_confidence(c: Option<f32>) -> TestCaseResult {
    if let Some(c) = c {
        prop_assert!(
            c.is_finite() && (0.0..=100.0).contains(&c),
            "confidence {c}"
        );
    }
    Ok(())
}

const DECISION_NAMES: &[&str] = &["decision answer", "snapshot", "frontier", "object"];

/// Every parser on one text, with the promises each makes about its `Ok` and `Err`.
fn check_all_parsers(text: &str, c: &Ctx, tally: &Tally) -> TestCaseResult {
    let r = parse_potential(text);
    tally.count("potential", &r);
    match r {
        Ok(p) => prop_assert!(
            p.score.is_finite() && (1.0..=5.0).contains(&p.score),
            "potential score {} for {text:?}",
            p.score
        ),
        Err(e) => check_parse_error("potential", text, &e, &["potential answer"])?,
    }

    let classes = classes();
    let r = parse_prefilter(text, &classes, c.top_k);
    tally.count("prefilter", &r);
    match r {
        Ok(list) => {
            prop_assert!(!list.is_empty() && list.len() <= c.top_k.max(1));
            for (i, class) in list.iter().enumerate() {
                prop_assert!(classes.contains(class), "unknown class {class}");
                prop_assert!(!list[..i].contains(class), "repeated class {class}");
            }
        }
        Err(e) => check_parse_error("prefilter", text, &e, &["prefilter answer"])?,
    }

    let r = parse_decision_goat(text, &c.objects_per_snapshot, c.n_frontiers);
    tally.count("decision-goat", &r);
    match r {
        Ok(d) => {
            match d.choice {
                GoatChoice::Object { snapshot, object } => prop_assert!(
                    c.objects_per_snapshot
                        .get(snapshot)
                        .is_some_and(|&n| object < n),
                    "object ({snapshot}, {object}) out of {:?}",
                    c.objects_per_snapshot
                ),
                GoatChoice::Frontier(f) => prop_assert!(f < c.n_frontiers),
            }
            check_confidence(d.confidence)?;
        }
        Err(e) => check_parse_error("decision-goat", text, &e, DECISION_NAMES)?,
    }

    let n_snapshots = c.objects_per_snapshot.len();
    let r = parse_decision_eqa(text, n_snapshots, c.n_frontiers);
    tally.count("decision-eqa", &r);
    match r {
        Ok(d) => {
            match d.choice {
                EqaChoice::Snapshot { snapshot, answer } => {
                    prop_assert!(snapshot < n_snapshots);
                    prop_assert!(!answer.trim().is_empty(), "empty answer for {text:?}");
                }
                EqaChoice::Frontier(f) => prop_assert!(f < c.n_frontiers),
            }
            check_confidence(d.confidence)?;
        }
        Err(e) => check_parse_error("decision-eqa", text, &e, DECISION_NAMES)?,
    }

    let r = parse_validate(text);
    tally.count("validate", &r);
    if let Err(e) = r {
        check_parse_error("validate", text, &e, &["validation answer"])?;
    }

    let r = parse_judge(text);
    tally.count("judge", &r);
    match r {
        Ok(m) => prop_assert!((1..=5).contains(&m), "mark {m}"),
        Err(e) => check_parse_error("judge", text, &e, &["judge"])?,
    }

    let r = parse_blind_answer(text);
    tally.count("blind-answer", &r);
    match r {
        Ok(a) => prop_assert!(!a.trim().is_empty()),
        Err(e) => check_parse_error("blind-answer", text, &e, &["blind answer"])?,
    }
    Ok(())
}

#[test]
fn parsers_take_arbitrary_bytes() {
    fuzz(
        "parsers/arbitrary bytes",
        2000,
        (proptest::collection::vec(any::<u8>(), 0..600), ctx()),
        |(bytes, c), tally| check_all_parsers(&String::from_utf8_lossy(&bytes), &c, tally),
    );
}

#[test]
fn parsers_take_near_miss_answers() {
    fuzz(
        "parsers/near-miss answers",
        2000,
        (
            proptest::sample::select(ANSWERS),
            proptest::collection::vec(mutation(), 1..4),
            ctx(),
        ),
        |(answer, edits, c), tally| {
            let text = edits.iter().fold(answer.to_owned(), |t, m| apply(&t, m));
            check_all_parsers(&text, &c, tally)
        },
    );
}

/// The valid answers themselves parse, so the near-misses start from something real.
#[test]
fn the_near_miss_corpus_starts_from_valid_answers() {
    let c = Ctx {
        objects_per_snapshot: vec![2, 2],
        n_frontiers: 3,
        top_k: 3,
    };
    assert!(parse_potential(ANSWERS[0]).is_ok());
    assert!(parse_prefilter(ANSWERS[3], &classes(), c.top_k).is_ok());
    assert!(parse_decision_goat(ANSWERS[6], &c.objects_per_snapshot, c.n_frontiers).is_ok());
    assert!(parse_decision_eqa(ANSWERS[10], 2, c.n_frontiers).is_ok());
    assert!(parse_validate(ANSWERS[13]).is_ok());
    assert_eq!(parse_judge(ANSWERS[16]), Ok(4));
    assert_eq!(
        parse_blind_answer(ANSWERS[19]).as_deref(),
        Ok("In the kitchen")
    );
}

// ---------------------------------------------------------------------------------------------
// Wire requests: valid ones from the sample prompts, and near-misses of them.

/// A chat-completions body for a request, as the OpenAI client sends it with grounding (the
/// server reads image parts by `scope.image_ids`, so a stub data URL stands in for pixels).
fn wire(req: &VlmRequest) -> ChatRequest {
    let mut parts = Vec::new();
    let mut image_ids = Vec::new();
    for p in &req.parts {
        match p {
            Part::Text(t) => parts.push(ContentPart::Text { text: t.clone() }),
            Part::Image(img) => {
                image_ids.push(img.id);
                parts.push(ContentPart::ImageUrl {
                    image_url: ImageUrl {
                        url: "data:image/jpeg;base64,AA==".into(),
                        detail: Some("high".into()),
                    },
                });
            }
        }
    }
    ChatRequest {
        model: "scope-surrogate".into(),
        messages: vec![ChatMessage {
            role: "user".into(),
            content: MessageContent::Parts(parts),
        }],
        temperature: Some(req.sampling.temperature),
        top_p: Some(req.sampling.top_p),
        max_tokens: Some(req.sampling.max_tokens),
        seed: req.sampling.seed,
        scope: Some(ScopeExtension {
            kind: req.kind,
            image_ids,
            grounding: req.grounding.clone(),
        }),
    }
}

/// One valid wire body per sample prompt (every call kind, with and without optional parts).
fn valid_bodies() -> Vec<Value> {
    let set = PromptSet::embedded().unwrap();
    samples()
        .iter()
        .map(|p| {
            let req = set.request(p.as_ref(), Sampling::default()).unwrap();
            serde_json::to_value(wire(&req)).unwrap()
        })
        .collect()
}

/// Values of the wrong type, size or depth to put where another value belongs.
fn odd_value() -> impl Strategy<Value = Value> {
    let deep = |n: usize| {
        let mut v = Value::Null;
        for _ in 0..n {
            v = Value::Array(vec![v]);
        }
        v
    };
    prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(Value::from),
        any::<u64>().prop_map(Value::from),
        proptest::sample::select(&[1e39, -1e39, 1e308, -0.0, 5e-324, 0.5, 4294967296.0][..])
            .prop_map(Value::from),
        "\\PC{0,20}".prop_map(Value::String),
        (1usize..20_000).prop_map(|n| Value::String("x".repeat(n))),
        Just(Value::Array(Vec::new())),
        Just(Value::Object(serde_json::Map::new())),
        (100usize..300).prop_map(deep),
        proptest::sample::select(
            &[
                "potential",
                "decision-goat",
                "DecisionGoat",
                "blind-answer",
                "user",
                "image_url",
                "text"
            ][..]
        )
        .prop_map(|s| Value::String(s.into())),
    ]
}

/// One edit of a JSON document.
#[derive(Clone, Debug)]
enum JsonEdit {
    /// Replace the `nth` node (in document order) with a value.
    Replace { nth: usize, with: Value },
    /// Remove the `nth` node from its parent object or array.
    Remove { nth: usize },
    /// Add an unknown key to the `nth` object.
    Extra { nth: usize, key: String },
    /// Repeat the `nth` array's elements `times` times.
    Grow { nth: usize, times: usize },
}

fn json_edit() -> impl Strategy<Value = JsonEdit> {
    prop_oneof![
        4 => (any::<usize>(), odd_value()).prop_map(|(nth, with)| JsonEdit::Replace { nth, with }),
        2 => any::<usize>().prop_map(|nth| JsonEdit::Remove { nth }),
        1 => (any::<usize>(), "[a-z_]{1,12}").prop_map(|(nth, key)| JsonEdit::Extra { nth, key }),
        1 => (any::<usize>(), 2usize..300).prop_map(|(nth, times)| JsonEdit::Grow { nth, times }),
    ]
}

fn count_nodes(v: &Value) -> usize {
    1 + match v {
        Value::Array(a) => a.iter().map(count_nodes).sum(),
        Value::Object(o) => o.values().map(count_nodes).sum(),
        _ => 0,
    }
}

/// The node `*nth` in pre-order (counting down), with a way to edit it in place.
fn visit(v: &mut Value, nth: &mut usize, f: &mut dyn FnMut(&mut Value)) -> bool {
    if *nth == 0 {
        f(v);
        return true;
    }
    *nth -= 1;
    match v {
        Value::Array(a) => a.iter_mut().any(|c| visit(c, nth, f)),
        Value::Object(o) => o.values_mut().any(|c| visit(c, nth, f)),
        _ => false,
    }
}

/// Removes the `*nth` non-root node.
fn remove(v: &mut Value, nth: &mut usize) -> bool {
    match v {
        Value::Array(a) => {
            for i in 0..a.len() {
                if *nth == 0 {
                    a.remove(i);
                    return true;
                }
                *nth -= 1;
                if remove(&mut a[i], nth) {
                    return true;
                }
            }
            false
        }
        Value::Object(o) => {
            let keys: Vec<String> = o.keys().cloned().collect();
            for k in keys {
                if *nth == 0 {
                    o.remove(&k);
                    return true;
                }
                *nth -= 1;
                if o.get_mut(&k).is_some_and(|c| remove(c, nth)) {
                    return true;
                }
            }
            false
        }
        _ => false,
    }
}

/// Most bytes (as JSON) a grown array may take: growing is for long inputs, not for ones that
/// take gigabytes (edits compound: a huge string in an array grown 300 times, inside another).
/// Large bodies have their own case (4 MB, `server_refuses_oversized_and_mistyped_bodies...`).
const MAX_GROWN_BYTES: usize = 1_000_000;

/// How many copies of an array of `bytes` bytes a `Grow` makes, within [`MAX_GROWN_BYTES`].
fn grown_times(times: usize, bytes: usize) -> usize {
    times.min(MAX_GROWN_BYTES / bytes.max(1)).max(1)
}

fn edit_json(v: &mut Value, e: &JsonEdit) {
    let n = count_nodes(v);
    match e {
        JsonEdit::Replace { nth, with } => {
            visit(v, &mut (nth % n), &mut |node| *node = with.clone());
        }
        JsonEdit::Remove { nth } => {
            remove(v, &mut (nth % n.saturating_sub(1).max(1)));
        }
        JsonEdit::Extra { nth, key } => {
            // The first object at or after the chosen node.
            let mut done = false;
            for k in 0..n {
                visit(v, &mut ((nth + k) % n), &mut |node| {
                    if let Value::Object(o) = node {
                        o.insert(key.clone(), Value::from(1));
                        done = true;
                    }
                });
                if done {
                    break;
                }
            }
        }
        JsonEdit::Grow { nth, times } => {
            let mut done = false;
            for k in 0..n {
                visit(v, &mut ((nth + k) % n), &mut |node| {
                    let bytes = serde_json::to_string(&*node).map_or(usize::MAX, |t| t.len());
                    if let Value::Array(a) = node
                        && !a.is_empty()
                    {
                        let copy = a.clone();
                        for _ in 1..grown_times(*times, bytes) {
                            a.extend(copy.iter().cloned());
                        }
                        done = true;
                    }
                });
                if done {
                    break;
                }
            }
        }
    }
}

/// A near-miss body: a valid one with JSON edits, then maybe a byte-level edit of its text.
#[derive(Clone, Debug)]
struct NearMiss {
    body: usize,
    edits: Vec<JsonEdit>,
    text_edit: Option<Mutation>,
}

fn near_miss() -> impl Strategy<Value = NearMiss> {
    (
        any::<usize>(),
        proptest::collection::vec(json_edit(), 0..4),
        proptest::option::weighted(0.3, mutation()),
    )
        .prop_map(|(body, edits, text_edit)| NearMiss {
            body,
            edits,
            text_edit,
        })
}

fn near_miss_bytes(bodies: &[Value], m: &NearMiss) -> Vec<u8> {
    let mut v = bodies[m.body % bodies.len()].clone();
    for e in &m.edits {
        edit_json(&mut v, e);
    }
    let text = v.to_string();
    match &m.text_edit {
        // Byte-level edits of a JSON text; a `Repeat` of a large body is capped to stay quick.
        Some(Mutation::Repeat { times }) => text.repeat((*times).min(3)).into_bytes(),
        Some(t) => apply(&text, t).into_bytes(),
        None => text.into_bytes(),
    }
}

fn sur_cfg() -> SurrogateConfig {
    SurrogateConfig {
        profile: NoiseProfileKind::Weak,
        time_scale: 0.0,
        ..SurrogateConfig::default()
    }
}

#[test]
fn wire_requests_are_rebuilt_or_refused_in_process() {
    let bodies = valid_bodies();
    let surrogate = Surrogate::new(&sur_cfg());
    fuzz("in-process wire requests", 3000, near_miss(), |m, tally| {
        let bytes = near_miss_bytes(&bodies, &m);
        let Ok(body) = serde_json::from_slice::<ChatRequest>(&bytes) else {
            tally.rejected("json");
            return Ok(());
        };
        tally.accepted("json");
        match request_from_wire(&body) {
            Ok(req) => {
                tally.accepted("request_from_wire");
                let ans = surrogate.answer(&req);
                // Only a prefilter over no classes has nothing to say.
                let nothing_to_name =
                    req.kind == CallKind::Prefilter && req.grounding.classes.is_empty();
                prop_assert!(
                    !ans.text.is_empty() || nothing_to_name,
                    "empty surrogate answer to {:?} {:?}",
                    req.kind,
                    req.grounding
                );
                // The answer goes through its kind's parser (used or refused, never a panic).
                let c = Ctx {
                    objects_per_snapshot: req
                        .grounding
                        .snapshots
                        .iter()
                        .map(|s| s.objects.len())
                        .collect(),
                    n_frontiers: req.grounding.frontiers.len(),
                    top_k: req.grounding.top_k as usize,
                };
                let used = match req.kind {
                    CallKind::Potential => parse_potential(&ans.text).is_ok(),
                    CallKind::Prefilter => {
                        parse_prefilter(&ans.text, &req.grounding.classes, c.top_k).is_ok()
                    }
                    CallKind::DecisionGoat => {
                        parse_decision_goat(&ans.text, &c.objects_per_snapshot, c.n_frontiers)
                            .is_ok()
                    }
                    CallKind::DecisionEqa => {
                        parse_decision_eqa(&ans.text, c.objects_per_snapshot.len(), c.n_frontiers)
                            .is_ok()
                    }
                    CallKind::Validate => parse_validate(&ans.text).is_ok(),
                    CallKind::AnswerJudge => parse_judge(&ans.text).is_ok(),
                    CallKind::BlindAnswer => parse_blind_answer(&ans.text).is_ok(),
                };
                if used {
                    tally.accepted("answer parsed");
                } else {
                    tally.rejected("answer parsed");
                }
            }
            Err(message) => {
                tally.rejected("request_from_wire");
                prop_assert!(
                    message.contains("scope") || message.contains("image"),
                    "request_from_wire message {message:?} names neither `scope` nor the images"
                );
            }
        }
        Ok(())
    });
}

// ---------------------------------------------------------------------------------------------
// The surrogate HTTP server

/// One HTTP/1.1 exchange on a fresh connection: the raw request bytes out, `(status, body)` back.
/// A connection closed before any response byte is an error (a crashed handler looks like that).
fn exchange(addr: SocketAddr, request: &[u8]) -> Result<(u16, Vec<u8>), String> {
    exchange_with(addr, request, false)
}

/// [`exchange`], closing the sending side after the request when `half_close` (so the server
/// does not wait out its request timeout for the rest of an incomplete request).
fn exchange_with(
    addr: SocketAddr,
    request: &[u8],
    half_close: bool,
) -> Result<(u16, Vec<u8>), String> {
    let mut s = TcpStream::connect(addr).map_err(|e| format!("connect: {e}"))?;
    s.set_read_timeout(Some(Duration::from_secs(30)))
        .map_err(|e| e.to_string())?;
    s.set_write_timeout(Some(Duration::from_secs(30)))
        .map_err(|e| e.to_string())?;
    // The server may answer (and close) before it has read everything, e.g. an oversized body.
    let wrote = s.write_all(request);
    if half_close {
        let _ = s.shutdown(std::net::Shutdown::Write);
    }
    let mut buf = Vec::new();
    let read = s.read_to_end(&mut buf);
    if buf.is_empty() {
        return Err(format!(
            "no response (write: {wrote:?}, read: {read:?}); did the server crash?"
        ));
    }
    let text = String::from_utf8_lossy(&buf);
    let status = text
        .strip_prefix("HTTP/1.1 ")
        .and_then(|r| r.get(..3))
        .and_then(|c| c.parse::<u16>().ok())
        .ok_or_else(|| format!("not an HTTP response: {:?}", &text[..text.len().min(200)]))?;
    let body = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .map_or_else(Vec::new, |i| buf[i + 4..].to_vec());
    Ok((status, body))
}

fn post(addr: SocketAddr, path: &str, content_type: Option<&str>, body: &[u8]) -> Vec<u8> {
    let mut head = format!(
        "POST {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Length: {}\r\nConnection: close\r\n",
        body.len()
    );
    if let Some(ct) = content_type {
        head.push_str(&format!("Content-Type: {ct}\r\n"));
    }
    head.push_str("\r\n");
    let mut out = head.into_bytes();
    out.extend_from_slice(body);
    out
}

/// What a refusal of a request body names: the body (not JSON, with line and column; or a value
/// at a JSON path), the content type, the size limit, or the missing `scope` extension or image
/// ids. `SCOPE_FUZZ_SHOW=1` prints every refusal.
const BODY_ERROR_NAMES: &[&str] = &[
    "request body",
    "content type",
    "larger than",
    "exceeded limit",
    "scope",
    "image",
];

/// What the server answered, classified: `Ok(true)` accepted (200 with a chat completion),
/// `Ok(false)` rejected with a 4xx whose JSON error message is not empty.
fn check_answer(what: &str, r: Result<(u16, Vec<u8>), String>) -> Result<bool, TestCaseError> {
    let (status, body) = r.map_err(|e| TestCaseError::fail(format!("{what}: {e}")))?;
    let text = String::from_utf8_lossy(&body);
    match status {
        200 => {
            let resp: ChatResponse = serde_json::from_slice(&body).map_err(|e| {
                TestCaseError::fail(format!(
                    "{what}: 200 with a body that is no chat completion ({e}): {text}"
                ))
            })?;
            prop_assert!(!resp.choices.is_empty(), "{what}: 200 without a choice");
            Ok(true)
        }
        400..=499 => {
            let err: ErrorBody = serde_json::from_slice(&body).map_err(|e| {
                TestCaseError::fail(format!(
                    "{what}: {status} without a JSON error body ({e}): {text:?}"
                ))
            })?;
            prop_assert!(
                !err.error.message.trim().is_empty(),
                "{what}: {status} with an empty message"
            );
            let lower = err.error.message.to_lowercase();
            prop_assert!(
                BODY_ERROR_NAMES.iter().any(|n| lower.contains(n)),
                "{what}: {status} message {:?} names none of {:?}",
                err.error.message,
                BODY_ERROR_NAMES
            );
            if std::env::var_os("SCOPE_FUZZ_SHOW").is_some() {
                eprintln!("{what}: {status} {}", err.error.message);
            }
            Ok(false)
        }
        _ => Err(TestCaseError::fail(format!(
            "{what}: status {status} for bad input: {text}"
        ))),
    }
}

/// A valid request still gets a 200 and `/v1/models` still lists the model.
fn assert_still_serving(srv: &RunningServer, bodies: &[Value]) {
    for (i, b) in bodies.iter().enumerate() {
        let bytes = b.to_string().into_bytes();
        let r = exchange(
            srv.addr,
            &post(
                srv.addr,
                "/v1/chat/completions",
                Some("application/json"),
                &bytes,
            ),
        );
        assert!(
            matches!(check_answer("valid request", r), Ok(true)),
            "valid body {i} refused after fuzzing"
        );
    }
    let models = format!(
        "GET /v1/models HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n",
        srv.addr
    );
    let (status, body) = exchange(srv.addr, models.as_bytes()).unwrap();
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    assert!(String::from_utf8_lossy(&body).contains("scope-surrogate"));
}

fn start() -> RunningServer {
    let mut cfg = sur_cfg();
    cfg.model = "scope-surrogate".into();
    spawn(&cfg, "127.0.0.1:0".parse().unwrap(), 2).unwrap()
}

#[test]
fn server_takes_arbitrary_bytes_as_request_bodies() {
    let srv = start();
    let addr = srv.addr;
    fuzz(
        "server/arbitrary body bytes",
        2000,
        (
            proptest::collection::vec(any::<u8>(), 0..2048),
            proptest::sample::select(&[Some("application/json"), None, Some("text/plain")][..]),
        ),
        |(bytes, ct), tally| {
            let r = exchange(addr, &post(addr, "/v1/chat/completions", ct, &bytes));
            let ok = check_answer("arbitrary body", r)?;
            if ok {
                tally.accepted("/v1/chat/completions");
            } else {
                tally.rejected("/v1/chat/completions");
            }
            Ok(())
        },
    );
    assert_still_serving(&srv, &valid_bodies());
}

#[test]
fn server_takes_near_miss_json_bodies() {
    let srv = start();
    let addr = srv.addr;
    let bodies = valid_bodies();
    fuzz(
        "server/near-miss JSON bodies",
        1500,
        near_miss(),
        |m, tally| {
            let bytes = near_miss_bytes(&bodies, &m);
            let r = exchange(
                addr,
                &post(
                    addr,
                    "/v1/chat/completions",
                    Some("application/json"),
                    &bytes,
                ),
            );
            if check_answer("near-miss body", r)? {
                tally.accepted("/v1/chat/completions");
            } else {
                tally.rejected("/v1/chat/completions");
            }
            Ok(())
        },
    );
    assert_still_serving(&srv, &bodies);
}

/// Garbage instead of HTTP: the server may refuse it or hang up, but must survive it.
#[test]
fn server_survives_garbage_http() {
    let srv = start();
    let addr = srv.addr;
    fuzz(
        "server/garbage HTTP",
        1000,
        proptest::collection::vec(any::<u8>(), 1..1024),
        |bytes, tally| {
            // Either a refusal or a closed connection; never a 5xx.
            match exchange_with(addr, &bytes, true) {
                Ok((status, _)) => {
                    prop_assert!(status < 500, "status {status} for garbage HTTP");
                    tally.rejected("garbage HTTP");
                }
                Err(_) => tally.rejected("garbage HTTP (connection closed)"),
            }
            Ok(())
        },
    );
    assert_still_serving(&srv, &valid_bodies());
}

/// Fixed edge cases: an oversized declared body, a large body, wrong content types, wrong
/// methods and paths, an empty body, wrong JSON types at the top level.
#[test]
fn server_refuses_oversized_and_mistyped_bodies_with_a_message() {
    let srv = start();
    let addr = srv.addr;
    let bodies = valid_bodies();
    let start_time = Instant::now();
    let message = |r: Result<(u16, Vec<u8>), String>| -> (u16, String) {
        let (status, body) = r.unwrap();
        let err: ErrorBody = serde_json::from_slice(&body).unwrap_or_else(|e| {
            panic!(
                "{status} without a JSON error ({e}): {}",
                String::from_utf8_lossy(&body)
            )
        });
        (status, err.error.message)
    };
    let mut rejected = 0;

    // A declared body over the limit: refused from the header alone.
    let head = format!(
        "POST /v1/chat/completions HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\n\
         Content-Length: 300000000\r\nConnection: close\r\n\r\n"
    );
    let (status, m) = message(exchange(addr, head.as_bytes()));
    assert!((400..500).contains(&status), "{status} {m}");
    assert!(m.contains("larger than") || m.contains("limit"), "{m}");
    rejected += 1;

    // 4 MB of noise, and 4 MB of valid text in a valid request.
    let noise: Vec<u8> = (0..4_000_000u32)
        .map(|i| (i.wrapping_mul(2654435761) >> 24) as u8)
        .collect();
    let (status, m) = message(exchange(
        addr,
        &post(
            addr,
            "/v1/chat/completions",
            Some("application/json"),
            &noise,
        ),
    ));
    assert!((400..500).contains(&status), "{status} {m}");
    rejected += 1;
    let mut big = bodies[0].clone();
    big["messages"][0]["content"]
        .as_array_mut()
        .unwrap()
        .push(serde_json::json!({"type": "text", "text": "a".repeat(4_000_000)}));
    let r = exchange(
        addr,
        &post(
            addr,
            "/v1/chat/completions",
            Some("application/json"),
            big.to_string().as_bytes(),
        ),
    );
    assert!(matches!(check_answer("4 MB valid", r), Ok(true)));

    // A huge offending value is quoted only in part.
    let mut huge = bodies[0].clone();
    huge["model"] = Value::Array(vec![Value::String("x".repeat(100_000))]);
    let (status, m) = message(exchange(
        addr,
        &post(
            addr,
            "/v1/chat/completions",
            Some("application/json"),
            huge.to_string().as_bytes(),
        ),
    ));
    assert!((400..500).contains(&status), "{status}");
    assert!(m.contains("at `model`") && m.chars().count() < 1000, "{m}");
    rejected += 1;

    // Valid JSON with the wrong content type, and without one.
    let valid = bodies[0].to_string().into_bytes();
    for ct in [
        Some("text/plain"),
        None,
        Some("application/x-www-form-urlencoded"),
    ] {
        let (status, m) = message(exchange(
            addr,
            &post(addr, "/v1/chat/completions", ct, &valid),
        ));
        assert!((400..500).contains(&status), "{ct:?}: {status} {m}");
        assert!(m.to_lowercase().contains("content type"), "{ct:?}: {m}");
        assert!(
            m.contains(ct.unwrap_or("no Content-Type header")),
            "{ct:?}: {m}"
        );
        rejected += 1;
    }

    // Wrong JSON at the top level, and an empty body; each message says what is wrong.
    // Every message names the cause, and for a wrong value its JSON path.
    let cases: &[(&str, &[&str])] = &[
        ("", &["not valid json", "eof"]),
        ("{\"model\": ", &["not valid json", "eof", "line 1 column"]),
        ("{\"model\": \"m\",}", &["not valid json", "line 1 column"]),
        ("null", &["request body:", "invalid type: null"]),
        ("[]", &["request body:", "expected struct chatrequest"]),
        ("42", &["request body:", "invalid type: integer"]),
        ("\"text\"", &["request body:", "invalid type: string"]),
        ("{}", &["request body:", "missing field `model`"]),
        (
            r#"{"model": 5, "messages": []}"#,
            &["at `model`", "expected a string"],
        ),
        (
            r#"{"model": "m", "messages": {}}"#,
            &["at `messages`", "expected a sequence"],
        ),
        (r#"{"model": "m", "messages": []}"#, &["`scope` extension"]),
        (
            r#"{"model": "m", "messages": [], "scope": 1}"#,
            &["at `scope`", "invalid type"],
        ),
        (
            r#"{"model": "m", "messages": [], "max_tokens": -1}"#,
            &["at `max_tokens`", "expected u32"],
        ),
        (
            r#"{"model": "m", "messages": [], "max_tokens": 1e40}"#,
            &["at `max_tokens`", "u32"],
        ),
        (
            r#"{"model": "m", "messages": [{"role": "user", "content": 1}]}"#,
            &[
                "at `messages[0].content`",
                "message content must be a string or an array of parts",
            ],
        ),
        (
            r#"{"model": "m", "messages": [{"role": "user"}]}"#,
            &["at `messages[0]`", "missing field `content`"],
        ),
        (
            r#"{"model": "m", "messages": [], "scope": {"kind": "dance", "image_ids": [], "grounding": {}}}"#,
            &["at `scope.kind`", "unknown variant `dance`"],
        ),
        (
            r#"{"model": "m", "messages": [], "scope": {"kind": "validate", "image_ids": [-1], "grounding": {}}}"#,
            &["at `scope.image_ids[0]`", "expected u64"],
        ),
    ];
    for (body, names) in cases {
        let (status, m) = message(exchange(
            addr,
            &post(
                addr,
                "/v1/chat/completions",
                Some("application/json"),
                body.as_bytes(),
            ),
        ));
        assert!((400..500).contains(&status), "{body}: {status} {m}");
        let lower = m.to_lowercase();
        for n in *names {
            assert!(
                lower.contains(n),
                "{body}: message {m:?} does not name {n:?}"
            );
        }
        rejected += 1;
    }

    // More image parts than ids.
    let mut v = bodies
        .iter()
        .find(|b| !b["scope"]["image_ids"].as_array().unwrap().is_empty())
        .unwrap()
        .clone();
    v["scope"]["image_ids"] = Value::Array(Vec::new());
    let (status, m) = message(exchange(
        addr,
        &post(
            addr,
            "/v1/chat/completions",
            Some("application/json"),
            v.to_string().as_bytes(),
        ),
    ));
    assert_eq!(status, 400, "{m}");
    assert!(m.contains("image"), "{m}");
    rejected += 1;

    // Wrong methods and paths are 4xx, not 5xx.
    for req in [
        format!("GET /v1/chat/completions HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"),
        format!(
            "POST /v1/models HTTP/1.1\r\nHost: {addr}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
        ),
        format!("DELETE /v1/nowhere HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"),
    ] {
        let (status, _) = exchange(addr, req.as_bytes()).unwrap();
        assert!((400..500).contains(&status), "{req:?}: {status}");
        rejected += 1;
    }

    assert_still_serving(&srv, &bodies);
    eprintln!(
        "fuzz server/edge cases: {rejected} rejected / 1 accepted (+{} valid after) in {:.2} s",
        bodies.len(),
        start_time.elapsed().as_secs_f64()
    );
}
