//! End-to-end tests of the telemetry of `scope`: the Chrome trace of a tiny `scope eval` holds
//! the span tree run → episode → subtask → step → actor handler → `vlm.call`; an OTLP
//! endpoint with nothing listening neither fails the run nor changes its results; a bad
//! `[telemetry]` value is bad input naming its key.
//!
//! How nesting is checked in an async-style Chrome trace: every span is a `b` event at its
//! creation and an `e` event at its close, and carries the id of its *root* span, not of its
//! parent. Two facts make time containment a sound check of the tree. (1) `tracing`'s registry
//! keeps a parent open until its last child closes, and a child is created while its parent is
//! open, so a child's `b` and `e` both fall inside its parent's interval. (2) With one episode,
//! the parents checked here (episode, subtasks, steps) are sequential: the same-named spans of
//! one root id never overlap, so their `b`/`e` events alternate and pair up unambiguously into
//! disjoint intervals. Then, for a kind of child, if every child event of that root lies inside
//! one of the parent intervals and each interval holds as many child `b`s as `e`s, every child
//! span begins and ends inside the same parent (by induction over the intervals in time order).
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};

/// Small, fast settings (as in tests/eval.rs): 128² views, latencies ×0.0005, 12 steps per
/// subtask, one episode.
const SMALL: &[&str] = &[
    "--episodes",
    "1",
    "--set",
    "agent.image_width=128",
    "--set",
    "agent.image_height=128",
    "--set",
    "map.frontier.snapshot_size_px=128",
    "--set",
    "vlm.surrogate.time_scale=0.0005",
    "--set",
    "runtime.step_budget_min=12",
    "--set",
    "runtime.step_budget_area_factor=0.0",
];

/// Runs `scope [before...] eval --out OUT --db OUT.db SMALL [after...]`.
fn eval(out: &Path, before: &[&str], after: &[&str]) -> Output {
    let db = out.with_extension("db");
    let mut args: Vec<&str> = before.to_vec();
    args.extend([
        "eval",
        "--out",
        out.to_str().unwrap(),
        "--db",
        db.to_str().unwrap(),
    ]);
    args.extend_from_slice(SMALL);
    args.extend_from_slice(after);
    Command::new(env!("CARGO_BIN_EXE_scope"))
        .args(&args)
        .env_remove("RUST_LOG")
        .output()
        .expect("the scope binary runs")
}

fn ok(o: &Output) {
    assert!(
        o.status.success(),
        "scope eval failed ({:?}):\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
}

/// One `b` or `e` event of the trace.
#[derive(Debug, Clone)]
struct SpanEvent {
    begin: bool,
    name: String,
    root: u64,
    ts: f64,
    args: Value,
}

impl SpanEvent {
    /// A span field as text (the layer records every field with `Debug`, strings quoted).
    fn arg(&self, key: &str) -> Option<String> {
        self.args
            .get(key)
            .and_then(Value::as_str)
            .map(|s| s.trim_matches('"').to_owned())
    }
}

fn span_events(trace: &Value) -> Vec<SpanEvent> {
    let mut evs: Vec<SpanEvent> = trace
        .as_array()
        .expect("the trace is a JSON array")
        .iter()
        .filter_map(|e| {
            let begin = match e["ph"].as_str()? {
                "b" => true,
                "e" => false,
                _ => return None,
            };
            Some(SpanEvent {
                begin,
                name: e["name"].as_str()?.to_owned(),
                root: e["id"].as_u64()?,
                ts: e["ts"].as_f64()?,
                args: e.get("args").cloned().unwrap_or(Value::Null),
            })
        })
        .collect();
    evs.sort_by(|a, b| a.ts.total_cmp(&b.ts));
    evs
}

/// The intervals of the spans named `name`, per root id; panics unless their events alternate
/// (the spans are sequential, see the module doc).
fn intervals(evs: &[SpanEvent], name: &str) -> BTreeMap<u64, Vec<(f64, f64)>> {
    let mut open: BTreeMap<u64, f64> = BTreeMap::new();
    let mut out: BTreeMap<u64, Vec<(f64, f64)>> = BTreeMap::new();
    for e in evs.iter().filter(|e| e.name == name) {
        if e.begin {
            let prev = open.insert(e.root, e.ts);
            assert!(
                prev.is_none(),
                "two `{name}` spans of root {} overlap",
                e.root
            );
        } else {
            let b = open
                .remove(&e.root)
                .unwrap_or_else(|| panic!("`{name}` ends before it begins"));
            out.entry(e.root).or_default().push((b, e.ts));
        }
    }
    assert!(open.is_empty(), "`{name}` spans never closed: {open:?}");
    out
}

/// Checks that every span selected by `child` (within a root that has `parent` spans) begins
/// and ends inside one `parent` span; returns how many such child spans there are.
fn contained(evs: &[SpanEvent], parent: &str, child: impl Fn(&SpanEvent) -> bool) -> usize {
    let parents = intervals(evs, parent);
    let mut total = 0;
    for (root, ivs) in &parents {
        let mut counts = vec![(0usize, 0usize); ivs.len()];
        for e in evs.iter().filter(|e| e.root == *root && child(e)) {
            let i = ivs
                .iter()
                .position(|(b, x)| *b <= e.ts && e.ts <= *x)
                .unwrap_or_else(|| {
                    panic!(
                        "a `{}` event at {} lies outside every `{parent}`",
                        e.name, e.ts
                    )
                });
            if e.begin {
                counts[i].0 += 1;
            } else {
                counts[i].1 += 1;
            }
        }
        for (i, (b, e)) in counts.iter().enumerate() {
            assert_eq!(
                b, e,
                "`{parent}` #{i} of root {root}: {b} children begin, {e} end"
            );
            total += b;
        }
    }
    total
}

#[test]
fn chrome_trace_holds_the_span_tree_of_a_run() {
    let dir = tempfile::tempdir().unwrap();
    let trace_path = dir.path().join("trace.json");
    let o = eval(
        &dir.path().join("out"),
        &["--trace-chrome", trace_path.to_str().unwrap()],
        &[],
    );
    ok(&o);
    let text = std::fs::read_to_string(&trace_path).expect("the trace file is written");
    let trace: Value = serde_json::from_str(&text).expect("the trace is valid JSON");
    let evs = span_events(&trace);

    // When the scheduler opens a `run` span, it must enclose the episodes.
    if evs.iter().any(|e| e.name == "run") {
        assert_eq!(contained(&evs, "run", |e| e.name == "episode"), 1);
    }
    assert_eq!(intervals(&evs, "episode").values().flatten().count(), 1);
    let subtasks = contained(&evs, "episode", |e| e.name == "subtask");
    assert!(subtasks >= 1, "no subtask inside the episode");
    let steps = contained(&evs, "subtask", |e| e.name == "step");
    assert!(steps >= 1, "no step inside a subtask");
    // Geodesics and goal pictures are asked for by the subtask between steps; everything else
    // an actor does is caused by a step.
    let in_step = |e: &SpanEvent| {
        e.name.starts_with("actor.")
            && !matches!(e.arg("kind").as_deref(), Some("geodesic" | "render_goal"))
    };
    assert!(
        contained(&evs, "step", in_step) >= steps,
        "actor spans in steps"
    );
    for actor in [
        "actor.env",
        "actor.perception",
        "actor.frontiers",
        "actor.potential",
        "actor.graph",
        "actor.policy",
        "actor.validator",
    ] {
        assert!(
            contained(&evs, "step", |e| in_step(e) && e.name == actor) >= 1,
            "no `{actor}` span inside a step"
        );
    }
    // Views per step (METHOD.md §2, §14): the first step of every subtask looks around with 7
    // views, every later step with 3 (the reference restarts its step counter per subtask).
    let subtask_ivs = intervals(&evs, "subtask");
    let step_ivs = intervals(&evs, "step");
    let observe_views = |b: f64, x: f64| -> Vec<u32> {
        evs.iter()
            .filter(|e| e.begin && e.name == "actor.env" && b <= e.ts && e.ts <= x)
            .filter(|e| e.arg("kind").as_deref() == Some("observe"))
            .filter_map(|e| e.arg("views").and_then(|v| v.parse::<u32>().ok()))
            .collect()
    };
    let mut first_steps = 0;
    for (root, subs) in &subtask_ivs {
        for &(sb, sx) in subs {
            let steps_in: Vec<(f64, f64)> = step_ivs
                .get(root)
                .into_iter()
                .flatten()
                .copied()
                .filter(|(b, x)| sb <= *b && *x <= sx)
                .collect();
            for (i, (b, x)) in steps_in.iter().enumerate() {
                let want = if i == 0 { 7 } else { 3 };
                assert_eq!(
                    observe_views(*b, *x),
                    vec![want],
                    "step {i} of a subtask observes {want} views"
                );
            }
            first_steps += usize::from(!steps_in.is_empty());
        }
    }
    assert!(
        first_steps >= 2,
        "the episode needs two subtasks to show it: {first_steps}"
    );
    let calls = contained(&evs, "step", |e| e.name == "vlm.call");
    assert!(calls >= 1, "no vlm.call inside a step");
    for e in evs.iter().filter(|e| e.name == "vlm.call") {
        assert!(
            e.arg("gen_ai.request.model").is_some_and(|m| !m.is_empty()),
            "vlm.call without gen_ai.request.model: {:?}",
            e.args
        );
        assert!(e.arg("gen_ai.operation.name").is_some(), "{:?}", e.args);
    }
}

#[test]
fn a_dead_otlp_collector_changes_nothing() {
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    let endpoint = format!("telemetry.otlp_endpoint=\"http://127.0.0.1:{port}/v1/traces\"");
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    ok(&eval(&a, &[], &[]));
    ok(&eval(&b, &[], &["--set", &endpoint]));
    let metrics = |out: &Path| -> Value {
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap()
    };
    assert_eq!(
        metrics(&a),
        metrics(&b),
        "metrics.json differs with OTLP on"
    );
}

#[test]
fn a_bad_telemetry_value_is_bad_input_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let o = eval(
        &dir.path().join("out"),
        &[],
        &["--set", "telemetry.otlp_shutdown_timeout_ms=-3"],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("telemetry.otlp_shutdown_timeout_ms"), "{err}");
}
