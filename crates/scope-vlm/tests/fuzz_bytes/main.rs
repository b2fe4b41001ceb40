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

mod parsers;
mod server;
mod wire;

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

/// Runs `check` on `cases` inputs drawn from `strategy` and prints the tally, the time and the
/// slowest input's time. The times are printed, never asserted: the machines are shared, and a
/// slow input once tripped a per-input limit on a loaded one (proptest then shrank it for most
/// of an hour). Inputs are kept small enough by their strategies instead.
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
        slowest.set(slowest.get().max(t.elapsed()));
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
