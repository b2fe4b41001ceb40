//! Fuzzing the layered configuration with arbitrary bytes (issue 13).
//!
//! Checks that no input makes the config loader panic and that every rejection names where the
//! bad value came from:
//!
//! - config files (`ScopeConfig::load(Some(file), &[])`): arbitrary bytes written to a file, and
//!   near-misses of `config/default.toml` (values swapped for odd ones — huge, negative,
//!   non-finite, of the wrong type —, misspelt and unknown keys, repeated tables, lines added,
//!   bytes spliced in, truncations); a read, syntax or field error must name the file, a field
//!   error and a range error the key;
//! - `--set` overrides (`ScopeConfig::load(None, &[..])` and `parse_override`): arbitrary
//!   strings and near-misses of real `section.key=value` settings (odd values, quoted and dotted
//!   keys, unknown leaves, sections set to values, inline tables); an error must name the
//!   `--set` argument, and a range error the key.
//!
//! An accepted configuration must validate and survive a round trip through TOML. Each test
//! prints how many inputs it tried, how many were rejected and accepted, and how long it took.
//!
//! One gap these checks do not cover, because the message is produced after the layers are
//! merged: a range error ([`ConfigError::Invalid`]) names the key and the value but not the
//! layer (file or `--set`) that set it.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test fails loudly on a broken setup

use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseResult, TestRunner};
use scope_core::config::{ConfigError, ScopeConfig, parse_override};
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

// ---------------------------------------------------------------------------------------------
// Harness: a proptest runner that counts rejected and accepted inputs per target.

/// The most one input may take.
const CASE_TIME_LIMIT: Duration = Duration::from_secs(5);

/// Rejected / accepted counts per fuzz target (and per error kind).
#[derive(Default)]
struct Tally(RefCell<BTreeMap<String, (usize, usize)>>);

impl Tally {
    fn count<T>(&self, target: &str, r: &Result<T, ConfigError>) {
        let mut m = self.0.borrow_mut();
        match r {
            Ok(_) => m.entry(target.to_owned()).or_default().1 += 1,
            Err(e) => m.entry(format!("{target} {}", kind(e))).or_default().0 += 1,
        }
    }
}

fn kind(e: &ConfigError) -> &'static str {
    match e {
        ConfigError::Read { .. } => "(read)",
        ConfigError::Syntax { .. } => "(syntax)",
        ConfigError::Field { .. } => "(field)",
        ConfigError::BadOverride { .. } => "(bad --set)",
        ConfigError::Invalid { .. } => "(range)",
    }
}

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
    let tally = tally.0.borrow();
    let (rejected, accepted) = tally
        .values()
        .fold((0, 0), |(r, a), (r2, a2)| (r + r2, a + a2));
    let counts: Vec<String> = tally
        .iter()
        .map(|(t, (r, a))| {
            if *a > 0 {
                format!("{t}: {a} accepted")
            } else {
                format!("{t}: {r} rejected")
            }
        })
        .collect();
    eprintln!(
        "fuzz {name}: {cases} inputs in {secs:.2} s (slowest {slowest_ms:.0} ms); {rejected} rejected / {accepted} accepted ({})",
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
        .join(format!("scope-core-fuzz-{}", std::process::id()))
        .join(name);
    std::fs::create_dir_all(&dir).unwrap();
    Scratch(dir)
}

// ---------------------------------------------------------------------------------------------
// Checks

/// Every leaf key of the configuration (`agent.hfov_deg`), from the defaults.
fn leaf_keys() -> Vec<String> {
    fn walk(prefix: &str, t: &toml::Table, out: &mut Vec<String>) {
        for (k, v) in t {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                toml::Value::Table(sub) if !sub.is_empty() => walk(&key, sub, out),
                _ => out.push(key),
            }
        }
    }
    let mut out = Vec::new();
    walk(
        "",
        &toml::Table::try_from(ScopeConfig::default()).unwrap(),
        &mut out,
    );
    out
}

/// An accepted configuration validates and comes back unchanged through TOML (compared as
/// text, since a NaN the config accepts is not equal to itself).
fn check_accepted(cfg: &ScopeConfig) -> TestCaseResult {
    prop_assert!(
        cfg.validate().is_ok(),
        "accepted but invalid: {:?}",
        cfg.validate()
    );
    let text = toml::to_string(cfg).unwrap();
    let back: ScopeConfig = toml::from_str(&text).unwrap();
    prop_assert_eq!(toml::to_string(&back).unwrap(), text);
    Ok(())
}

/// A rejection names where the value came from (`origin`: the file path or `--set <arg>`), and
/// a field or range error names a non-empty key.
fn check_rejection(e: &ConfigError, origin: &str, leaves: &[String]) -> TestCaseResult {
    let shown = e.to_string();
    prop_assert!(!shown.trim().is_empty(), "empty message");
    match e {
        ConfigError::Invalid { key, .. } => {
            // Range errors name the key (not the layer, see the module doc): a leaf, or a table
            // such as one entry of `vlm.prices` (`vlm.prices."gpt-4o"`).
            let bare = key.replace('"', "");
            prop_assert!(
                leaves
                    .iter()
                    .any(|l| *l == bare || l.starts_with(&format!("{bare}."))),
                "range error names `{key}`, not a config key: {shown}"
            );
            prop_assert!(shown.contains(&format!("`{key}`")), "{shown}");
        }
        ConfigError::Field { key, message, .. } => {
            prop_assert!(shown.contains(origin), "{shown:?} does not name {origin:?}");
            prop_assert!(!key.trim().is_empty(), "field error without a key: {shown}");
            prop_assert!(
                !message.trim().is_empty(),
                "field error without a reason: {shown}"
            );
            prop_assert!(shown.contains(&format!("`{key}`")), "{shown}");
        }
        _ => prop_assert!(shown.contains(origin), "{shown:?} does not name {origin:?}"),
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Config files

/// TOML values that do not belong where a number or a string does.
const ODD_VALUES: &[&str] = &[
    "-1",
    "0",
    "-0.0",
    "1e400",
    "1e38",
    "1e20",
    "-1e38",
    "inf",
    "-inf",
    "nan",
    "9223372036854775807",
    "9223372036854775808",
    "4294967296",
    "65536",
    "0x7fffffff",
    "0b1",
    "1_000",
    "1e-400",
    "\"\"",
    "\"x\"",
    "\"oracle\"",
    "\"\\u0000\"",
    "'''multi\nline'''",
    "[]",
    "[1, \"a\"]",
    "[0.35, 0.85]",
    "{}",
    "{ a = 1 }",
    "true",
    "1979-05-27T07:32:00Z",
    "07:32:00",
    "=",
    "",
];

/// Lines added to a file.
const ODD_LINES: &[&str] = &[
    "unknown = 1",
    "[agent]\nhfov_deg = 1000",
    "[[agent]]",
    "agent = 5",
    "agent.hfov_deg.x = 1",
    "\"agent\".\"hfov_deg\" = 9e99",
    "[vlm.surrogate.nope]",
    "[agent]",
    "[]",
    "a = [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[1]]]]",
    "\u{FEFF}[agent]",
    "key = \"\u{202E}\u{0301}\"",
];

/// One edit of a TOML text.
#[derive(Clone, Debug)]
enum TomlEdit {
    /// Replace the value of the `nth` `key = value` line.
    Value { nth: usize, with: &'static str },
    /// Insert a character into the key of the `nth` `key = value` line.
    Key { nth: usize, at: usize, ch: char },
    /// Repeat the `nth` `[table]` header at the end.
    Header { nth: usize },
    /// Insert a line before line `at`.
    Line { at: usize, text: &'static str },
    /// Insert bytes.
    Splice { at: usize, bytes: Vec<u8> },
    /// Cut at a byte offset.
    Truncate { at: usize },
}

fn toml_edit() -> impl Strategy<Value = TomlEdit> {
    prop_oneof![
        5 => (any::<usize>(), proptest::sample::select(ODD_VALUES))
            .prop_map(|(nth, with)| TomlEdit::Value { nth, with }),
        2 => (any::<usize>(), any::<usize>(), prop_oneof![Just('_'), Just('.'), Just(' '), Just('"'), Just('x'), any::<char>()])
            .prop_map(|(nth, at, ch)| TomlEdit::Key { nth, at, ch }),
        1 => any::<usize>().prop_map(|nth| TomlEdit::Header { nth }),
        2 => (any::<usize>(), proptest::sample::select(ODD_LINES))
            .prop_map(|(at, text)| TomlEdit::Line { at, text }),
        1 => (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..12))
            .prop_map(|(at, bytes)| TomlEdit::Splice { at, bytes }),
        1 => any::<usize>().prop_map(|at| TomlEdit::Truncate { at }),
    ]
}

fn edit_toml(text: &[u8], e: &TomlEdit) -> Vec<u8> {
    let s = String::from_utf8_lossy(text).into_owned();
    let mut lines: Vec<String> = s.lines().map(str::to_owned).collect();
    let assignments: Vec<usize> = lines
        .iter()
        .enumerate()
        .filter(|(_, l)| !l.trim_start().starts_with('#') && l.contains(" = "))
        .map(|(i, _)| i)
        .collect();
    let headers: Vec<usize> = lines
        .iter()
        .enumerate()
        .filter(|(_, l)| l.trim_start().starts_with('['))
        .map(|(i, _)| i)
        .collect();
    match e {
        TomlEdit::Value { nth, with } => {
            if let Some(&i) = assignments.get(nth % assignments.len().max(1)) {
                let key = lines[i].split(" = ").next().unwrap_or_default().to_owned();
                lines[i] = format!("{key} = {with}");
            }
        }
        TomlEdit::Key { nth, at, ch } => {
            if let Some(&i) = assignments.get(nth % assignments.len().max(1)) {
                let line = &lines[i];
                let key_len = line.find(" = ").unwrap_or(0);
                let mut p = at % (key_len + 1);
                while !line.is_char_boundary(p) {
                    p -= 1;
                }
                lines[i] = format!("{}{ch}{}", &line[..p], &line[p..]);
            }
        }
        TomlEdit::Header { nth } => {
            if let Some(&i) = headers.get(nth % headers.len().max(1)) {
                let h = lines[i].clone();
                lines.push(h);
                lines.push("x = 1".into());
            }
        }
        TomlEdit::Line { at, text } => {
            let i = at % (lines.len() + 1);
            lines.insert(i, (*text).to_owned());
        }
        TomlEdit::Splice { at, bytes } => {
            let mut b = text.to_vec();
            let i = at % (b.len() + 1);
            b.splice(i..i, bytes.iter().copied());
            return b;
        }
        TomlEdit::Truncate { at } => {
            let mut b = text.to_vec();
            b.truncate(at % (b.len() + 1));
            return b;
        }
    }
    let mut out = lines.join("\n");
    out.push('\n');
    out.into_bytes()
}

fn default_toml() -> Vec<u8> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The loader on one file's bytes.
fn check_file(path: &Path, bytes: &[u8], leaves: &[String], tally: &Tally) -> TestCaseResult {
    write_fresh(path, bytes);
    let r = ScopeConfig::load(Some(path), &[]);
    tally.count("load(file)", &r);
    match &r {
        Ok(cfg) => check_accepted(cfg),
        Err(e) => check_rejection(e, &path.display().to_string(), leaves),
    }
}

#[test]
fn config_files_take_arbitrary_bytes() {
    let dir = scratch("bytes");
    let path = dir.join("fuzz.toml");
    let leaves = leaf_keys();
    fuzz(
        "config files/arbitrary bytes",
        3000,
        proptest::collection::vec(any::<u8>(), 0..1024),
        |bytes, tally| {
            // As they are (mostly not UTF-8: a read error), and as text the TOML parser reads.
            check_file(&path, &bytes, &leaves, tally)?;
            let text = String::from_utf8_lossy(&bytes).into_owned();
            check_file(&path, text.as_bytes(), &leaves, tally)
        },
    );
}

#[test]
fn config_files_take_near_misses_of_the_default_file() {
    let dir = scratch("near-miss");
    let path = dir.join("fuzz.toml");
    let leaves = leaf_keys();
    let base = default_toml();
    fuzz(
        "config files/near-miss default.toml",
        1500,
        proptest::collection::vec(toml_edit(), 1..4),
        |edits, tally| {
            let bytes = edits.iter().fold(base.clone(), |b, e| edit_toml(&b, e));
            check_file(&path, &bytes, &leaves, tally)
        },
    );
}

/// The unedited default file loads and equals the built-in defaults, so the near-misses start
/// from a valid file; a missing file is a read error naming it.
#[test]
fn the_default_file_loads_and_a_missing_one_is_named() {
    let dir = scratch("default");
    let path = dir.join("default.toml");
    std::fs::write(&path, default_toml()).unwrap();
    assert_eq!(
        ScopeConfig::load(Some(&path), &[]).unwrap(),
        ScopeConfig::default()
    );
    let missing = dir.join("missing.toml");
    let e = ScopeConfig::load(Some(&missing), &[]).unwrap_err();
    assert!(matches!(e, ConfigError::Read { .. }), "{e}");
    assert!(
        e.to_string().contains(&missing.display().to_string()),
        "{e}"
    );
}

// ---------------------------------------------------------------------------------------------
// --set overrides

/// `ScopeConfig::load` and `parse_override` on a list of overrides. An error names the first
/// argument that fails (`--set <arg>`), or for a range error the key.
fn check_overrides(args: &[String], leaves: &[String], tally: &Tally) -> TestCaseResult {
    for a in args {
        match parse_override(a) {
            Ok(o) => {
                prop_assert!(!o.path.is_empty() && o.path.iter().all(|p| !p.is_empty()));
                tally.count("parse_override", &Ok::<(), ConfigError>(()));
            }
            Err(e) => {
                prop_assert!(
                    matches!(e, ConfigError::BadOverride { .. }),
                    "parse_override gave {e:?}"
                );
                check_rejection(&e, &format!("--set {a}"), leaves)?;
                tally.count("parse_override", &Err::<(), _>(e));
            }
        }
    }
    let r = ScopeConfig::load(None, args);
    tally.count("load(--set)", &r);
    match &r {
        Ok(cfg) => check_accepted(cfg),
        Err(e @ ConfigError::Invalid { .. }) => check_rejection(e, "", leaves),
        Err(e) => {
            let shown = e.to_string();
            let named = args.iter().find(|a| shown.contains(&format!("--set {a}")));
            prop_assert!(
                named.is_some(),
                "{shown:?} names none of the arguments {args:?}"
            );
            check_rejection(
                e,
                &format!("--set {}", named.unwrap_or(&String::new())),
                leaves,
            )
        }
    }
}

#[test]
fn overrides_take_arbitrary_strings() {
    let leaves = leaf_keys();
    fuzz(
        "--set/arbitrary strings",
        3000,
        proptest::collection::vec(
            prop_oneof![
                proptest::collection::vec(any::<u8>(), 0..120)
                    .prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
                "\\PC{0,60}",
                "[a-z.]{1,20}=\\PC{0,20}",
            ],
            1..4,
        ),
        |args, tally| check_overrides(&args, &leaves, tally),
    );
}

/// How a near-miss override spells its key.
#[derive(Clone, Debug)]
enum KeyStyle {
    /// `section.key` as it is.
    Plain,
    /// Every segment quoted: `"section"."key"`.
    Quoted,
    /// Spaces around the dots.
    Spaced,
    /// A character inserted at an offset.
    Typo(usize, char),
    /// Only the first `n` segments (a section set to a value).
    Prefix(usize),
    /// One more segment below the leaf.
    Deeper,
    /// A trailing dot.
    TrailingDot,
}

fn key_style() -> impl Strategy<Value = KeyStyle> {
    prop_oneof![
        4 => Just(KeyStyle::Plain),
        1 => Just(KeyStyle::Quoted),
        1 => Just(KeyStyle::Spaced),
        2 => (any::<usize>(), prop_oneof![Just('_'), Just('.'), Just(' '), Just('"'), Just('='), any::<char>()])
            .prop_map(|(at, c)| KeyStyle::Typo(at, c)),
        1 => (1usize..3).prop_map(KeyStyle::Prefix),
        1 => Just(KeyStyle::Deeper),
        1 => Just(KeyStyle::TrailingDot),
    ]
}

fn spell(key: &str, style: &KeyStyle) -> String {
    let segs: Vec<&str> = key.split('.').collect();
    match style {
        KeyStyle::Plain => key.to_owned(),
        KeyStyle::Quoted => segs
            .iter()
            .map(|s| format!("\"{s}\""))
            .collect::<Vec<_>>()
            .join("."),
        KeyStyle::Spaced => segs.join(" . "),
        KeyStyle::Typo(at, c) => {
            let mut p = at % (key.len() + 1);
            while !key.is_char_boundary(p) {
                p -= 1;
            }
            format!("{}{c}{}", &key[..p], &key[p..])
        }
        KeyStyle::Prefix(n) => segs[..(*n).min(segs.len())].join("."),
        KeyStyle::Deeper => format!("{key}.deeper"),
        KeyStyle::TrailingDot => format!("{key}."),
    }
}

#[test]
fn overrides_take_near_misses_of_real_settings() {
    let leaves = leaf_keys();
    let n = leaves.len();
    fuzz(
        "--set/near-miss settings",
        3000,
        proptest::collection::vec(
            (
                any::<usize>(),
                key_style(),
                prop_oneof![
                    3 => proptest::sample::select(ODD_VALUES).prop_map(str::to_owned),
                    1 => "\\PC{0,12}",
                    1 => (any::<usize>(), proptest::sample::select(ODD_VALUES))
                        .prop_map(|(k, v)| format!("{{ k{} = {v} }}", k % 5)),
                ],
            ),
            1..4,
        ),
        |settings, tally| {
            let args: Vec<String> = settings
                .iter()
                .map(|(k, style, v)| format!("{}={v}", spell(&leaves[k % n], style)))
                .collect();
            check_overrides(&args, &leaves, tally)
        },
    );
}

/// The overrides the README shows load, so the near-misses start from real settings.
#[test]
fn documented_overrides_load() {
    let cfg = ScopeConfig::load(
        None,
        &[
            "vlm.surrogate.profile=\"oracle\"".into(),
            "agent.image_width=320".into(),
            "agent.image_height=320".into(),
            "vlm.surrogate.profile=oracle".into(),
        ],
    )
    .unwrap();
    assert_eq!(cfg.agent.image_width, 320);
    let e = ScopeConfig::load(None, &["agent.hfov_deg=500".into()]).unwrap_err();
    assert!(e.to_string().contains("`agent.hfov_deg`"), "{e}");
    let e = ScopeConfig::load(None, &["agent.nope=1".into()]).unwrap_err();
    let shown = e.to_string();
    assert!(
        shown.starts_with("--set agent.nope=1: key `agent.nope"),
        "{shown}"
    );
    assert!(shown.contains("unknown field `nope`"), "{shown}");
}
