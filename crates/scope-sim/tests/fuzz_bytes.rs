//! Fuzzing the simulator's loaders with arbitrary bytes (issue 13).
//!
//! Checks that no input makes a loader panic and that every rejection is an `Err` whose message
//! names the file (or the origin given) and, where the loader reports one, the field:
//!
//! - GOAT-Bench content files (`load_goat_content`, `parse_json` + `normalise_goat`) and A-EQA
//!   question lists (`load_aeqa`, `parse_json` + `normalise_aeqa`): arbitrary bytes, near-misses
//!   of the fixture's files in the real formats (`episodes::fixture::write_fixture`: values of
//!   the wrong type, odd numbers, missing and extra keys, grown arrays, byte splices,
//!   truncations), gzip-wrapped garbage, truncated gzip streams and bytes behind the gzip magic;
//! - scene files (`SceneSpec::read` / `SceneSpec::from_json`): arbitrary bytes and near-misses of
//!   a generated house; a scene the loader accepts must also build a `SimWorld` or be refused
//!   with a message;
//! - glTF import (`gltf_io::import_slice` / `import_glb`): pure noise, noise behind a GLB header,
//!   truncations and byte edits of a house exported by `to_glb_bytes`, and GLBs rebuilt around
//!   an edited JSON chunk (valid framing, broken document); an accepted file must hold finite
//!   vertices and in-range indices and turn into a ray-cast world or be refused with a message.
//!
//! Each test prints how many inputs it tried, how many were rejected and accepted, and how long
//! it took.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test fails loudly on a broken setup

use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseError, TestCaseResult, TestRunner};
use scope_core::config::{EpisodesConfig, ScopeConfig};
use scope_sim::episodes::EpisodeError;
use scope_sim::episodes::aeqa::AeqaQuestionRecord;
use scope_sim::episodes::fixture::{FIXTURE_AEQA_FILE, FIXTURE_GOAT_FILES, write_fixture};
use scope_sim::episodes::goat::GoatContentFile;
use scope_sim::episodes::load::{
    load_aeqa, load_goat_content, normalise_aeqa, normalise_goat, parse_json, read_maybe_gz,
};
use scope_sim::gltf_io::{GltfError, ImportedScene, import_glb, import_slice, to_glb_bytes};
use scope_sim::scene::{SceneError, SceneSpec, generate::generate};
use scope_sim::sim_world::SimWorld;
use serde_json::Value;
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

// ---------------------------------------------------------------------------------------------
// Harness: a proptest runner that counts rejected and accepted inputs per target.

/// Rejected / accepted counts per fuzz target.
#[derive(Default)]
struct Tally(RefCell<BTreeMap<&'static str, (usize, usize)>>);

impl Tally {
    fn count<T, E>(&self, target: &'static str, r: &Result<T, E>) {
        let mut m = self.0.borrow_mut();
        let e = m.entry(target).or_default();
        match r {
            Ok(_) => e.1 += 1,
            Err(_) => e.0 += 1,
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

/// Writes a scratch file afresh: removed first, because rewriting a file in place makes ext4
/// flush it to disk (its replace-by-truncate heuristic), which costs milliseconds per input.
fn write_fresh(path: &Path, bytes: &[u8]) {
    let _ = std::fs::remove_file(path);
    std::fs::write(path, bytes).unwrap();
}

/// A scratch directory for one test's files, removed when the test ends (passed or not).
struct Scratch(PathBuf);

impl std::ops::Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
        // The per-process parent goes once its last test is done.
        if let Some(parent) = self.0.parent() {
            let _ = std::fs::remove_dir(parent);
        }
    }
}

fn scratch(name: &str) -> Scratch {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("scope-sim-fuzz-{}", std::process::id()))
        .join(name);
    std::fs::create_dir_all(&dir).unwrap();
    Scratch(dir)
}

// ---------------------------------------------------------------------------------------------
// Error checks: every rejection names its origin and, where there is one, the field.

fn check_episode_error(e: &EpisodeError, origin: &str) -> TestCaseResult {
    let shown = e.to_string();
    prop_assert!(!shown.trim().is_empty(), "empty message");
    prop_assert!(
        shown.contains(origin),
        "message {shown:?} does not name {origin:?}"
    );
    match e {
        EpisodeError::Parse { field, message, .. }
        | EpisodeError::Invalid { field, message, .. } => {
            prop_assert!(!field.trim().is_empty(), "no field in {shown:?}");
            prop_assert!(!message.trim().is_empty(), "no message in {shown:?}");
            prop_assert!(
                shown.contains(field.as_str()),
                "{shown:?} hides field {field:?}"
            );
        }
        EpisodeError::Io { .. } => {}
        other => prop_assert!(false, "a loader gave an unexpected error kind: {other:?}"),
    }
    Ok(())
}

fn check_scene_error(e: &SceneError, origin: &str) -> TestCaseResult {
    let shown = e.to_string();
    prop_assert!(
        shown.contains(origin),
        "message {shown:?} does not name {origin:?}"
    );
    match e {
        SceneError::Parse { field, message, .. } | SceneError::Invalid { field, message, .. } => {
            prop_assert!(!field.trim().is_empty(), "no field in {shown:?}");
            prop_assert!(!message.trim().is_empty(), "no message in {shown:?}");
            prop_assert!(
                shown.contains(field.as_str()),
                "{shown:?} hides field {field:?}"
            );
        }
        SceneError::Io { .. } => {}
    }
    Ok(())
}

fn check_gltf_error(e: &GltfError, origin: &str) -> TestCaseResult {
    let shown = e.to_string();
    prop_assert!(
        shown.contains(origin),
        "message {shown:?} does not name {origin:?}"
    );
    match e {
        GltfError::Invalid { field, message, .. } => {
            prop_assert!(!field.trim().is_empty(), "no field in {shown:?}");
            prop_assert!(!message.trim().is_empty(), "no message in {shown:?}");
        }
        GltfError::Parse { source, .. } => {
            prop_assert!(
                !source.to_string().trim().is_empty(),
                "no reason in {shown:?}"
            );
        }
        GltfError::Ray { mesh, .. } => {
            prop_assert!(
                shown.contains(mesh.as_str()),
                "{shown:?} hides mesh {mesh:?}"
            );
        }
        GltfError::Io { .. } => {}
        GltfError::Encode(_) => prop_assert!(false, "an import gave an encode error: {shown}"),
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Edits: of JSON documents (structure) and of byte strings.

/// Numbers where a small count, index or coordinate belongs.
const ODD_NUMBERS: &[f64] = &[
    0.0,
    -1.0,
    1.0,
    -0.0,
    0.5,
    1e-45,
    1e39,
    -1e39,
    1e308,
    4294967295.0,
    4294967296.0,
    9007199254740993.0,
    f64::MAX,
];

/// Values of the wrong type, size or depth.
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
        proptest::sample::select(ODD_NUMBERS).prop_map(Value::from),
        "\\PC{0,20}".prop_map(Value::String),
        (1usize..100_000).prop_map(|n| Value::String("x".repeat(n))),
        Just(Value::Array(Vec::new())),
        Just(Value::Array(vec![Value::from(0.0); 3])),
        Just(Value::Array(vec![Value::from(0.0); 4])),
        Just(Value::Object(serde_json::Map::new())),
        (100usize..300).prop_map(deep),
        proptest::sample::select(
            &[
                "object",
                "description",
                "image",
                "",
                "a/.basis.glb",
                "00826-",
                "SCALAR",
                "VEC3"
            ][..]
        )
        .prop_map(|s| Value::String(s.into())),
    ]
}

/// One edit of a JSON document; `nth` picks a node in document order.
#[derive(Clone, Debug)]
enum JsonEdit {
    /// Replace a node with a value.
    Replace { nth: usize, with: Value },
    /// Replace a number with an odd number.
    Number { nth: usize, with: f64 },
    /// Remove a node from its parent.
    Remove { nth: usize },
    /// Add an unknown key to an object.
    Extra { nth: usize, key: String },
    /// Repeat an array's elements.
    Grow { nth: usize, times: usize },
}

fn json_edit() -> impl Strategy<Value = JsonEdit> {
    prop_oneof![
        3 => (any::<usize>(), odd_value()).prop_map(|(nth, with)| JsonEdit::Replace { nth, with }),
        3 => (any::<usize>(), proptest::sample::select(ODD_NUMBERS))
            .prop_map(|(nth, with)| JsonEdit::Number { nth, with }),
        2 => any::<usize>().prop_map(|nth| JsonEdit::Remove { nth }),
        1 => (any::<usize>(), "[a-z_]{1,12}").prop_map(|(nth, key)| JsonEdit::Extra { nth, key }),
        1 => (any::<usize>(), 2usize..50).prop_map(|(nth, times)| JsonEdit::Grow { nth, times }),
    ]
}

/// Visits nodes in pre-order; `f` says whether it consumed the node it was given.
fn walk(v: &mut Value, f: &mut dyn FnMut(&mut Value) -> bool) -> bool {
    if f(v) {
        return true;
    }
    match v {
        Value::Array(a) => a.iter_mut().any(|c| walk(c, f)),
        Value::Object(o) => o.values_mut().any(|c| walk(c, f)),
        _ => false,
    }
}

fn count(v: &Value, pred: &dyn Fn(&Value) -> bool) -> usize {
    usize::from(pred(v))
        + match v {
            Value::Array(a) => a.iter().map(|c| count(c, pred)).sum(),
            Value::Object(o) => o.values().map(|c| count(c, pred)).sum(),
            _ => 0,
        }
}

/// Applies `f` to the `nth` node (modulo their number) for which `pred` holds.
fn at_nth(v: &mut Value, nth: usize, pred: &dyn Fn(&Value) -> bool, f: &mut dyn FnMut(&mut Value)) {
    let n = count(v, pred);
    if n == 0 {
        return;
    }
    let mut left = nth % n;
    walk(v, &mut |node| {
        if !pred(node) {
            return false;
        }
        if left == 0 {
            f(node);
            return true;
        }
        left -= 1;
        false
    });
}

/// Removes the `nth` child (in pre-order over all containers' children).
fn remove_nth(v: &mut Value, nth: usize) {
    let children = |v: &Value| match v {
        Value::Array(a) => a.len(),
        Value::Object(o) => o.len(),
        _ => 0,
    };
    let total: usize = {
        fn sum(v: &Value, c: &dyn Fn(&Value) -> usize) -> usize {
            c(v) + match v {
                Value::Array(a) => a.iter().map(|x| sum(x, c)).sum(),
                Value::Object(o) => o.values().map(|x| sum(x, c)).sum(),
                _ => 0,
            }
        }
        sum(v, &children)
    };
    if total == 0 {
        return;
    }
    let mut left = nth % total;
    walk(v, &mut |node| {
        let n = children(node);
        if left >= n {
            left -= n;
            return false;
        }
        match node {
            Value::Array(a) => {
                a.remove(left);
            }
            Value::Object(o) => {
                let k = o.keys().nth(left).cloned().unwrap_or_default();
                o.remove(&k);
            }
            _ => {}
        }
        true
    });
}

/// Most bytes (as JSON) a grown array may take: growing is for long inputs, not for ones that
/// take gigabytes (edits compound: a huge string in an array grown 300 times, inside another).
const MAX_GROWN_BYTES: usize = 4_000_000;

/// How many copies of an array of `bytes` bytes a `Grow` makes, within [`MAX_GROWN_BYTES`].
fn grown_times(times: usize, bytes: usize) -> usize {
    times.min(MAX_GROWN_BYTES / bytes.max(1)).max(1)
}

fn edit_json(v: &mut Value, e: &JsonEdit) {
    match e {
        JsonEdit::Replace { nth, with } => at_nth(v, *nth, &|_| true, &mut |n| *n = with.clone()),
        JsonEdit::Number { nth, with } => at_nth(v, *nth, &Value::is_number, &mut |n| {
            *n = Value::from(*with);
        }),
        JsonEdit::Remove { nth } => remove_nth(v, *nth),
        JsonEdit::Extra { nth, key } => at_nth(v, *nth, &Value::is_object, &mut |n| {
            if let Value::Object(o) = n {
                o.insert(key.clone(), Value::from(1));
            }
        }),
        JsonEdit::Grow { nth, times } => at_nth(
            v,
            *nth,
            &|n| n.as_array().is_some_and(|a| !a.is_empty()),
            &mut |n| {
                let bytes = serde_json::to_string(&*n).map_or(usize::MAX, |t| t.len());
                if let Value::Array(a) = n {
                    let copy = a.clone();
                    for _ in 1..grown_times(*times, bytes) {
                        a.extend(copy.iter().cloned());
                    }
                }
            },
        ),
    }
}

/// One edit of a byte string; offsets are taken modulo the length.
#[derive(Clone, Debug)]
enum ByteEdit {
    /// Insert bytes.
    Splice { at: usize, bytes: Vec<u8> },
    /// Cut at an offset.
    Truncate { at: usize },
    /// Overwrite four bytes with a little-endian `u32` (lengths and counts in binary formats).
    Word { at: usize, value: u32 },
    /// Flip one bit.
    Flip { at: usize, bit: u8 },
}

fn byte_edit() -> impl Strategy<Value = ByteEdit> {
    prop_oneof![
        (
            any::<usize>(),
            proptest::collection::vec(any::<u8>(), 1..16)
        )
            .prop_map(|(at, bytes)| ByteEdit::Splice { at, bytes }),
        any::<usize>().prop_map(|at| ByteEdit::Truncate { at }),
        (
            any::<usize>(),
            prop_oneof![
                Just(0u32),
                Just(1),
                Just(3),
                Just(u32::MAX),
                Just(0x7fff_ffff),
                any::<u32>()
            ]
        )
            .prop_map(|(at, value)| ByteEdit::Word { at, value }),
        (any::<usize>(), 0u8..8).prop_map(|(at, bit)| ByteEdit::Flip { at, bit }),
    ]
}

fn edit_bytes(b: &mut Vec<u8>, e: &ByteEdit) {
    match e {
        ByteEdit::Splice { at, bytes } => {
            let i = at % (b.len() + 1);
            b.splice(i..i, bytes.iter().copied());
        }
        ByteEdit::Truncate { at } => b.truncate(at % (b.len() + 1)),
        ByteEdit::Word { at, value } => {
            if b.len() >= 4 {
                let i = at % (b.len() - 3);
                b[i..i + 4].copy_from_slice(&value.to_le_bytes());
            }
        }
        ByteEdit::Flip { at, bit } => {
            if !b.is_empty() {
                let i = at % b.len();
                b[i] ^= 1 << bit;
            }
        }
    }
}

/// A near-miss of a JSON document: structural edits, then maybe byte edits of its text.
fn near_miss_json(base: &Value, edits: &[JsonEdit], bytes: &[ByteEdit]) -> Vec<u8> {
    let mut v = base.clone();
    for e in edits {
        edit_json(&mut v, e);
    }
    let mut out = v.to_string().into_bytes();
    for e in bytes {
        edit_bytes(&mut out, e);
    }
    out
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    gz.write_all(bytes).unwrap();
    gz.finish().unwrap()
}

// ---------------------------------------------------------------------------------------------
// GOAT-Bench content and A-EQA lists

/// The fixture's GOAT content documents (plain and gunzipped) and its A-EQA list, as JSON.
struct Datasets {
    goat: Vec<Value>,
    aeqa: Value,
}

fn datasets(dir: &Path) -> Datasets {
    write_fixture(dir).unwrap();
    let goat = FIXTURE_GOAT_FILES
        .iter()
        .map(|f| serde_json::from_slice(&read_maybe_gz(&dir.join(f)).unwrap()).unwrap())
        .collect();
    let aeqa =
        serde_json::from_slice(&read_maybe_gz(&dir.join(FIXTURE_AEQA_FILE)).unwrap()).unwrap();
    Datasets { goat, aeqa }
}

/// How the bytes reach the loader.
#[derive(Clone, Copy, Debug)]
enum Wrapping {
    /// A `.json` file.
    Plain,
    /// A `.json.gz` file holding the gzip of the bytes.
    Gzip,
    /// A `.json.gz` file holding the gzip of the bytes, cut short (by the per-mille given).
    CutGzip(u16),
    /// A `.json` file whose bytes start with the gzip magic.
    Magic,
}

fn wrapping() -> impl Strategy<Value = Wrapping> {
    prop_oneof![
        4 => Just(Wrapping::Plain),
        2 => Just(Wrapping::Gzip),
        1 => (0u16..1000).prop_map(Wrapping::CutGzip),
        1 => Just(Wrapping::Magic),
    ]
}

/// Writes `bytes` the way `w` says; returns the file.
fn write_wrapped(dir: &Path, stem: &str, bytes: &[u8], w: Wrapping) -> PathBuf {
    let (name, data) = match w {
        Wrapping::Plain => (format!("{stem}.json"), bytes.to_vec()),
        Wrapping::Gzip => (format!("{stem}.json.gz"), gzip(bytes)),
        Wrapping::CutGzip(per_mille) => {
            let mut g = gzip(bytes);
            g.truncate(g.len() * usize::from(per_mille) / 1000);
            (format!("{stem}.json.gz"), g)
        }
        Wrapping::Magic => {
            let mut g = vec![0x1f, 0x8b];
            g.extend_from_slice(bytes);
            (format!("{stem}.json"), g)
        }
    };
    let path = dir.join(name);
    write_fresh(&path, &data);
    path
}

/// The GOAT loader on one file, through the file and through `parse_json` + `normalise_goat`.
fn check_goat(path: &Path, bytes: &[u8], plain: bool, tally: &Tally) -> TestCaseResult {
    let cfg = EpisodesConfig::default();
    let origin = path.display().to_string();
    let r = load_goat_content(path, &cfg);
    tally.count("load_goat_content", &r);
    match &r {
        Ok(load) => {
            for ep in &load.episodes {
                prop_assert!(
                    !ep.subtasks.is_empty(),
                    "episode {} kept without subtasks",
                    ep.id
                );
                prop_assert!(ep.start.position.iter().all(|c| c.is_finite()));
                prop_assert!(ep.start.yaw_rad.is_finite());
                for s in &ep.subtasks {
                    prop_assert!(
                        !s.goals.is_empty(),
                        "subtask {} without goals",
                        s.task_index
                    );
                }
            }
        }
        Err(e) => check_episode_error(e, &origin)?,
    }
    if plain {
        // The same bytes in memory, named by a made-up origin.
        let origin = "<fuzz goat>";
        let parsed = parse_json::<GoatContentFile>(bytes, origin)
            .and_then(|f| normalise_goat(&f, origin, &cfg));
        prop_assert_eq!(parsed.is_ok(), r.is_ok(), "file and memory disagree");
        if let Err(e) = &parsed {
            check_episode_error(e, origin)?;
        }
    }
    Ok(())
}

fn check_aeqa(path: &Path, bytes: &[u8], plain: bool, tally: &Tally) -> TestCaseResult {
    let origin = path.display().to_string();
    let r = load_aeqa(path);
    tally.count("load_aeqa", &r);
    match &r {
        Ok(qs) => {
            for q in qs {
                prop_assert!(q.start.position.iter().all(|c| c.is_finite()));
                prop_assert!(!q.scene.0.is_empty());
            }
        }
        Err(e) => check_episode_error(e, &origin)?,
    }
    if plain {
        let origin = "<fuzz aeqa>";
        let parsed = parse_json::<Vec<AeqaQuestionRecord>>(bytes, origin)
            .and_then(|r| normalise_aeqa(&r, origin));
        prop_assert_eq!(parsed.is_ok(), r.is_ok(), "file and memory disagree");
        if let Err(e) = &parsed {
            check_episode_error(e, origin)?;
        }
    }
    Ok(())
}

#[test]
fn episode_loaders_take_arbitrary_bytes() {
    let dir = scratch("episodes-bytes");
    fuzz(
        "episode loaders/arbitrary bytes",
        8000,
        (proptest::collection::vec(any::<u8>(), 0..1024), wrapping()),
        |(bytes, w), tally| {
            let plain = matches!(w, Wrapping::Plain);
            check_goat(
                &write_wrapped(&dir, "content", &bytes, w),
                &bytes,
                plain,
                tally,
            )?;
            check_aeqa(
                &write_wrapped(&dir, "questions", &bytes, w),
                &bytes,
                plain,
                tally,
            )
        },
    );
}

#[test]
fn goat_loader_takes_near_miss_content_files() {
    let dir = scratch("goat-near-miss");
    let data = datasets(&dir.join("fixture"));
    fuzz(
        "GOAT content/near-miss files",
        8000,
        (
            any::<usize>(),
            proptest::collection::vec(json_edit(), 1..4),
            proptest::collection::vec(byte_edit(), 0..2),
            wrapping(),
        ),
        |(which, edits, byte_edits, w), tally| {
            let bytes = near_miss_json(&data.goat[which % data.goat.len()], &edits, &byte_edits);
            let plain = matches!(w, Wrapping::Plain);
            check_goat(
                &write_wrapped(&dir, "content", &bytes, w),
                &bytes,
                plain,
                tally,
            )
        },
    );
}

#[test]
fn aeqa_loader_takes_near_miss_question_lists() {
    let dir = scratch("aeqa-near-miss");
    let data = datasets(&dir.join("fixture"));
    fuzz(
        "A-EQA list/near-miss files",
        8000,
        (
            proptest::collection::vec(json_edit(), 1..4),
            proptest::collection::vec(byte_edit(), 0..2),
            wrapping(),
        ),
        |(edits, byte_edits, w), tally| {
            let bytes = near_miss_json(&data.aeqa, &edits, &byte_edits);
            let plain = matches!(w, Wrapping::Plain);
            check_aeqa(
                &write_wrapped(&dir, "questions", &bytes, w),
                &bytes,
                plain,
                tally,
            )
        },
    );
}

/// The unedited fixture loads, so the near-misses start from valid files.
#[test]
fn the_fixture_documents_load_as_they_are() {
    let dir = scratch("fixture-as-is");
    let data = datasets(&dir.join("fixture"));
    let cfg = EpisodesConfig::default();
    for g in &data.goat {
        let f: GoatContentFile = parse_json(g.to_string().as_bytes(), "<fixture>").unwrap();
        assert!(
            !normalise_goat(&f, "<fixture>", &cfg)
                .unwrap()
                .episodes
                .is_empty()
        );
    }
    let r: Vec<AeqaQuestionRecord> =
        parse_json(data.aeqa.to_string().as_bytes(), "<fixture>").unwrap();
    assert!(!normalise_aeqa(&r, "<fixture>").unwrap().is_empty());
}

// ---------------------------------------------------------------------------------------------
// Scene files

fn house() -> SceneSpec {
    let cfg = ScopeConfig::default();
    generate(3, &cfg.scene, &cfg.agent).unwrap()
}

/// The scene loader on one file and on the same text in memory.
fn check_scene(
    path: &Path,
    bytes: &[u8],
    tally: &Tally,
) -> Result<Option<SceneSpec>, TestCaseError> {
    let origin = path.display().to_string();
    let r = SceneSpec::read(path);
    tally.count("SceneSpec::read", &r);
    if let Err(e) = &r {
        check_scene_error(e, &origin)?;
    }
    if let Ok(text) = std::str::from_utf8(bytes) {
        let m = SceneSpec::from_json(text, "<fuzz scene>");
        prop_assert_eq!(m.is_ok(), r.is_ok(), "file and memory disagree");
        if let Err(e) = &m {
            check_scene_error(e, "<fuzz scene>")?;
        }
    }
    Ok(r.ok())
}

#[test]
fn scene_loader_takes_arbitrary_bytes() {
    let dir = scratch("scene-bytes");
    let path = dir.join("house.json");
    fuzz(
        "scene files/arbitrary bytes",
        10000,
        proptest::collection::vec(any::<u8>(), 0..1024),
        |bytes, tally| {
            write_fresh(&path, &bytes);
            check_scene(&path, &bytes, tally).map(|_| ())
        },
    );
}

#[test]
fn scene_loader_takes_near_miss_houses() {
    let dir = scratch("scene-near-miss");
    let path = dir.join("house.json");
    let base = serde_json::to_value(house()).unwrap();
    let cfg = ScopeConfig::default();
    fuzz(
        "scene files/near-miss houses",
        3000,
        (
            proptest::collection::vec(json_edit(), 1..4),
            proptest::collection::vec(byte_edit(), 0..2),
        ),
        |(edits, byte_edits), tally| {
            let bytes = near_miss_json(&base, &edits, &byte_edits);
            write_fresh(&path, &bytes);
            if let Some(scene) = check_scene(&path, &bytes, tally)? {
                // An accepted scene builds a world, or the world says why not.
                let id = scene.scene_id.to_string();
                let w = SimWorld::new(scene, &cfg);
                tally.count("SimWorld::new", &w);
                if let Err(e) = w {
                    let shown = e.to_string();
                    prop_assert!(shown.contains(&id), "{shown:?} does not name scene {id}");
                }
            }
            Ok(())
        },
    );
}

/// Regression: a scene file with one object 1e30 m wide was accepted, and building its world
/// took 212 s (1e6 m: 2 s), because an object's parts grow with its size (a kitchen counter's
/// doors, a radiator's fins). Objects must now lie inside the house, whose bounds are at most
/// `MAX_SCENE_EXTENT_M` wide.
#[test]
fn regression_a_huge_object_made_building_the_world_take_minutes() {
    let base = serde_json::to_value(house()).unwrap();
    for size in [1e30, 1e6, 1e3] {
        let mut v = base.clone();
        v["objects"][0]["size"][0] = Value::from(size);
        let t = Instant::now();
        let e = SceneSpec::from_json(&v.to_string(), "huge.json").unwrap_err();
        assert!(t.elapsed().as_secs_f64() < 1.0);
        let shown = e.to_string();
        assert!(
            matches!(&e, SceneError::Invalid { field, .. } if field == "objects[0]"),
            "{shown}"
        );
        assert!(
            shown.starts_with("huge.json: objects[0]: ") && shown.contains("outside the house"),
            "{shown}"
        );
    }
    // A house as wide as the limit allows still builds its world quickly or says why not.
    let mut v = base.clone();
    v["bounds"]["max"][0] = Value::from(900.0);
    v["objects"][0]["size"][0] = Value::from(800.0);
    v["objects"][0]["center"][0] = Value::from(450.0);
    v["objects"][0]["yaw_rad"] = Value::from(0.0);
    let scene = SceneSpec::from_json(&v.to_string(), "wide.json").unwrap();
    let t = Instant::now();
    let _ = SimWorld::new(scene, &ScopeConfig::default());
    assert!(t.elapsed() < CASE_TIME_LIMIT, "{:?}", t.elapsed());
}

/// Regression: a scene file with an infinite (1e39 read as f32) or negative wall height, floor
/// height, bounds or door width was accepted; each is now refused naming the field.
#[test]
fn regression_non_finite_house_dimensions_were_accepted() {
    let base = serde_json::to_value(house()).unwrap();
    let cases: &[(&str, f64, &str)] = &[
        ("/wall_height_m", 1e39, "wall_height_m"),
        ("/wall_height_m", -1.0, "wall_height_m"),
        ("/wall_height_m", 0.0, "wall_height_m"),
        ("/floor_y", -1e39, "floor_y"),
        ("/bounds/min/0", -1e39, "bounds"),
        ("/bounds/max/1", 1e6, "bounds"),
        ("/rooms/0/rect/max/0", 1e6, "rooms[0].rect"),
        ("/doors/0/width_m", -1.0, "doors[0].width_m"),
        ("/doors/0/width_m", 1e39, "doors[0].width_m"),
        ("/doors/0/center/1", 1e39, "doors[0].center"),
    ];
    for (pointer, value, field) in cases {
        let mut v = base.clone();
        *v.pointer_mut(pointer).unwrap() = Value::from(*value);
        let e = SceneSpec::from_json(&v.to_string(), "odd.json").unwrap_err();
        let shown = e.to_string();
        // A value past f32's range may already be refused by the JSON reader (whether it is
        // depends on serde_json's features in the build: `cargo test --workspace` enables more
        // than `-p scope-sim`); either way the error names the file and the field.
        if value.abs() > f64::from(f32::MAX) && !matches!(&e, SceneError::Invalid { .. }) {
            let leaf = field.split(['.', '[']).next().unwrap_or(field);
            assert!(
                shown.starts_with("odd.json: ") && shown.contains(leaf),
                "{pointer} = {value}: {shown}"
            );
            continue;
        }
        assert!(
            matches!(&e, SceneError::Invalid { field: f, .. } if f == field),
            "{pointer} = {value}: {shown}"
        );
        assert!(
            shown.starts_with(&format!("odd.json: {field}: ")),
            "{shown}"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// glTF import

/// A GLB rebuilt from a JSON chunk and a BIN chunk, with correct lengths and padding.
fn glb(json: &[u8], bin: &[u8]) -> Vec<u8> {
    let pad = |b: &[u8], with: u8| {
        let mut v = b.to_vec();
        while !v.len().is_multiple_of(4) {
            v.push(with);
        }
        v
    };
    let (json, bin) = (pad(json, b' '), pad(bin, 0));
    let total = 12 + 8 + json.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    if !bin.is_empty() {
        out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&bin);
    }
    out
}

/// The JSON and BIN chunks of a GLB written by `to_glb_bytes`.
fn chunks(glb: &[u8]) -> (Value, Vec<u8>) {
    let u32_at = |i: usize| u32::from_le_bytes(glb[i..i + 4].try_into().unwrap()) as usize;
    let json_len = u32_at(12);
    let json = serde_json::from_slice(&glb[20..20 + json_len]).unwrap();
    let bin_at = 20 + json_len;
    let bin = if glb.len() > bin_at + 8 {
        glb[bin_at + 8..bin_at + 8 + u32_at(bin_at)].to_vec()
    } else {
        Vec::new()
    };
    (json, bin)
}

/// The importer on one byte string; an accepted file must hold usable meshes.
fn check_gltf(
    bytes: &[u8],
    origin: &str,
    tally: &Tally,
) -> Result<Option<ImportedScene>, TestCaseError> {
    let r = import_slice(bytes, None, origin);
    tally.count("import_slice", &r);
    match r {
        Ok(scene) => {
            prop_assert_eq!(scene.source.as_str(), origin);
            for m in &scene.meshes {
                prop_assert!(m.instance.0 != 0, "mesh {} without an instance", m.name);
                prop_assert!(m.vertices.iter().flatten().all(|c| c.is_finite()));
                let n = m.vertices.len();
                prop_assert!(
                    m.indices.iter().flatten().all(|&i| (i as usize) < n),
                    "mesh {} indexes past its {n} vertices",
                    m.name
                );
            }
            Ok(Some(scene))
        }
        Err(e) => {
            check_gltf_error(&e, origin)?;
            Ok(None)
        }
    }
}

/// An accepted import turns into a ray-cast world, or says which mesh it refused.
fn check_ray_world(scene: ImportedScene, origin: &str, tally: &Tally) -> TestCaseResult {
    let r = scene.into_ray_world();
    tally.count("into_ray_world", &r);
    if let Err(e) = &r {
        check_gltf_error(e, origin)?;
    }
    Ok(())
}

/// A small house keeps each case quick (the importer reads every mesh of it).
fn small_house_glb() -> Vec<u8> {
    let mut scene = house();
    let keep: Vec<_> = scene.objects.iter().take(6).map(|o| o.instance).collect();
    scene.objects.retain(|o| keep.contains(&o.instance));
    scene.objects.iter_mut().for_each(|o| {
        if o.support.is_some_and(|s| !keep.contains(&s)) {
            o.support = None;
        }
    });
    scene.structure.truncate(8);
    scene.validate("<small house>").unwrap();
    to_glb_bytes(&scene).unwrap()
}

#[test]
fn gltf_import_takes_noise() {
    fuzz(
        "glTF/noise",
        10000,
        (
            proptest::collection::vec(any::<u8>(), 0..2048),
            prop_oneof![Just(None), Just(Some(b"glTF")), Just(Some(b"{\"as"))],
        ),
        |(noise, prefix), tally| {
            let mut bytes = Vec::new();
            if let Some(p) = prefix {
                bytes.extend_from_slice(p);
                if p == b"glTF" {
                    bytes.extend_from_slice(&2u32.to_le_bytes());
                    bytes.extend_from_slice(&((noise.len() + 12) as u32).to_le_bytes());
                }
            }
            bytes.extend_from_slice(&noise);
            if let Some(scene) = check_gltf(&bytes, "noise.glb", tally)? {
                check_ray_world(scene, "noise.glb", tally)?;
            }
            Ok(())
        },
    );
}

#[test]
fn gltf_import_takes_edited_houses() {
    let base = small_house_glb();
    eprintln!("glTF base: {} bytes", base.len());
    fuzz(
        "glTF/byte edits of a house",
        10000,
        proptest::collection::vec(byte_edit(), 1..4),
        |edits, tally| {
            let mut bytes = base.clone();
            for e in &edits {
                edit_bytes(&mut bytes, e);
            }
            if let Some(scene) = check_gltf(&bytes, "house.glb", tally)? {
                check_ray_world(scene, "house.glb", tally)?;
            }
            Ok(())
        },
    );
}

#[test]
fn gltf_import_takes_houses_with_edited_json_chunks() {
    let (json, bin) = chunks(&small_house_glb());
    fuzz(
        "glTF/edited JSON chunk",
        5000,
        (proptest::collection::vec(json_edit(), 1..4), any::<bool>()),
        |(edits, as_glb), tally| {
            let mut doc = json.clone();
            for e in &edits {
                edit_json(&mut doc, e);
            }
            let text = doc.to_string();
            // As a GLB around the original BIN chunk, or as a `.gltf` text with no buffers.
            let bytes = if as_glb {
                glb(text.as_bytes(), &bin)
            } else {
                text.into_bytes()
            };
            if let Some(scene) = check_gltf(&bytes, "edited.glb", tally)? {
                check_ray_world(scene, "edited.glb", tally)?;
            }
            Ok(())
        },
    );
}

/// Regression: a GLB whose header declares a total length under 12 bytes panicked inside the
/// `gltf` reader ("attempt to subtract with overflow", debug builds); it is now an `Invalid`
/// error naming the origin and the header length.
#[test]
fn regression_a_glb_length_shorter_than_its_header_panicked() {
    let mut bytes = small_house_glb();
    for length in [0u32, 1, 11] {
        bytes[8..12].copy_from_slice(&length.to_le_bytes());
        let e = import_slice(&bytes, None, "short.glb").unwrap_err();
        let shown = e.to_string();
        assert!(
            matches!(&e, GltfError::Invalid { field, .. } if field == "GLB header length"),
            "{shown}"
        );
        assert!(
            shown.starts_with("short.glb: GLB header length: "),
            "{shown}"
        );
        assert!(
            shown.contains(&format!("declares {length} bytes")),
            "{shown}"
        );
    }
    // Twelve and more go to the reader (which takes the chunks as they are): no panic.
    bytes[8..12].copy_from_slice(&12u32.to_le_bytes());
    if let Err(e) = import_slice(&bytes, None, "short.glb") {
        assert!(e.to_string().starts_with("short.glb: "), "{e}");
    }
}

/// Regression: a primitive whose `POSITION` names a missing accessor panicked inside the `gltf`
/// validator ("index out of bounds"); it is now an `Invalid` error naming the attribute.
#[test]
fn regression_a_position_accessor_index_out_of_range_panicked() {
    let (json, bin) = chunks(&small_house_glb());
    let n = json["accessors"].as_array().unwrap().len();
    for (doc, text) in [
        (
            {
                let mut d = json.clone();
                d["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = Value::from(n);
                d
            },
            "as GLB",
        ),
        (
            {
                let mut d = json.clone();
                d["accessors"] = Value::Array(Vec::new());
                d
            },
            "without accessors",
        ),
    ] {
        let bytes = glb(doc.to_string().as_bytes(), &bin);
        let e = import_slice(&bytes, None, "positions.glb").unwrap_err();
        let shown = e.to_string();
        assert!(
            matches!(&e, GltfError::Invalid { field, .. }
                if field == "meshes[0].primitives[0].attributes.POSITION"),
            "{text}: {shown}"
        );
        assert!(
            shown.starts_with(
                "positions.glb: meshes[0].primitives[0].attributes.POSITION: accessor "
            ),
            "{shown}"
        );
    }
}

/// The file path version: bytes on disk, errors naming the path.
#[test]
fn gltf_files_name_their_path() {
    let dir = scratch("gltf-files");
    let path = dir.join("house.glb");
    let base = small_house_glb();
    let origin = path.display().to_string();
    fuzz(
        "glTF/files",
        3000,
        proptest::collection::vec(byte_edit(), 0..3),
        |edits, tally| {
            let mut bytes = base.clone();
            for e in &edits {
                edit_bytes(&mut bytes, e);
            }
            write_fresh(&path, &bytes);
            let r = import_glb(&path);
            tally.count("import_glb", &r);
            if let Err(e) = &r {
                check_gltf_error(e, &origin)?;
            }
            Ok(())
        },
    );
    let missing = dir.join("missing.glb");
    let e = import_glb(&missing).unwrap_err();
    assert!(
        e.to_string().contains(&missing.display().to_string()),
        "{e}"
    );
}
