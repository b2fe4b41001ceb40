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

mod episodes;
mod gltf;
mod scenes;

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

fn house() -> SceneSpec {
    let cfg = ScopeConfig::default();
    generate(3, &cfg.scene, &cfg.agent).unwrap()
}
