//! Tolerant parsers for every answer kind.
//!
//! Real models wrap answers in markdown (`**Frontier 2**`), change case, add preambles ("Sure!
//! Based on the images...") and trailing punctuation, or answer in JSON. The parsers work on a
//! token view of each line (words and numbers, punctuation and emphasis dropped) and accept all of
//! that. What they cannot use — a missing field, an index out of range, no verdict — is a
//! [`ParseError`] whose `note` is a short corrective sentence for the re-ask
//! ([`crate::VlmRequest::with_correction`]). No input makes them panic (property-tested).

use std::fmt;

/// An answer that cannot be used, with a corrective note for the re-ask.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{message}")]
pub struct ParseError {
    /// What is wrong (for logs).
    pub message: String,
    /// One or two sentences telling the model what to fix.
    pub note: String,
}

fn err(message: impl Into<String>, note: impl Into<String>) -> ParseError {
    ParseError {
        message: message.into(),
        note: note.into(),
    }
}

/// A Low / Medium / High rating (METHOD.md §6).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rating {
    /// Low: 1.5.
    Low,
    /// Medium: 3.0.
    Medium,
    /// High: 4.5.
    High,
}

impl Rating {
    /// The numeric value: High 4.5, Medium 3.0, Low 1.5.
    pub fn value(self) -> f32 {
        match self {
            Rating::Low => 1.5,
            Rating::Medium => 3.0,
            Rating::High => 4.5,
        }
    }

    /// The value of an optional rating: a missing one counts 3.0.
    pub fn value_or_default(r: Option<Rating>) -> f32 {
        r.map_or(3.0, Rating::value)
    }

    /// The word the prompts use.
    pub fn as_str(self) -> &'static str {
        match self {
            Rating::Low => "Low",
            Rating::Medium => "Medium",
            Rating::High => "High",
        }
    }
}

impl fmt::Display for Rating {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A parsed potential estimate.
#[derive(Clone, Debug, PartialEq)]
pub struct PotentialAnswer {
    /// Semantic richness.
    pub semantic: Option<Rating>,
    /// Explorability.
    pub explore: Option<Rating>,
    /// Goal relevance.
    pub goal: Option<Rating>,
    /// Overall potential score, clamped to [1, 5].
    pub score: f32,
    /// The explanation, possibly empty.
    pub reason: String,
}

/// A GOAT decision choice (indices are 0-based, as in the prompts).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GoatChoice {
    /// `Snapshot i, Object j`.
    Object {
        /// Snapshot index.
        snapshot: usize,
        /// Object index within the snapshot.
        object: usize,
    },
    /// `Frontier i`.
    Frontier(usize),
}

/// A parsed GOAT decision.
#[derive(Clone, Debug, PartialEq)]
pub struct GoatDecision {
    /// The choice.
    pub choice: GoatChoice,
    /// Stated confidence in [0, 100], if given.
    pub confidence: Option<f32>,
    /// The reason, possibly empty.
    pub reason: String,
}

/// An A-EQA decision choice.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum EqaChoice {
    /// `Snapshot i` with the answer to the question.
    Snapshot {
        /// Snapshot index.
        snapshot: usize,
        /// The answer.
        answer: String,
    },
    /// `Frontier i`.
    Frontier(usize),
}

/// A parsed A-EQA decision.
#[derive(Clone, Debug, PartialEq)]
pub struct EqaDecision {
    /// The choice.
    pub choice: EqaChoice,
    /// Stated confidence in [0, 100], if given.
    pub confidence: Option<f32>,
    /// The reason, possibly empty.
    pub reason: String,
}

/// A validator verdict.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// The target is there: act.
    Confirm,
    /// It is not: reconsider.
    Reject,
}

/// A parsed validation.
#[derive(Clone, Debug, PartialEq)]
pub struct Validation {
    /// The verdict.
    pub verdict: Verdict,
    /// The reason, possibly empty.
    pub reason: String,
}

// ---------------------------------------------------------------------------------------------
// Token view

#[derive(Clone, Debug, PartialEq)]
enum Tok {
    Word(String),
    Num(f64),
}

/// Removes markdown emphasis, headers, quotes, bullets and code fences from a line.
fn clean_line(line: &str) -> String {
    let mut s: String = line
        .chars()
        .filter(|c| !matches!(c, '*' | '`' | '#' | '>'))
        .collect();
    s = s.replace("__", "");
    let t = s.trim();
    let t = t
        .strip_prefix("- ")
        .or_else(|| t.strip_prefix("• "))
        .unwrap_or(t);
    t.trim().to_owned()
}

/// Words (lower-case ASCII letters) and numbers; a letter/digit boundary splits (`Frontier2`).
fn tokens(s: &str) -> Vec<Tok> {
    let mut out = Vec::new();
    let chars: Vec<char> = s.chars().collect();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        if c.is_ascii_alphabetic() {
            let start = i;
            while i < chars.len() && chars[i].is_ascii_alphabetic() {
                i += 1;
            }
            let w: String = chars[start..i].iter().collect();
            out.push(Tok::Word(w.to_ascii_lowercase()));
        } else if c.is_ascii_digit() {
            let start = i;
            while i < chars.len() && chars[i].is_ascii_digit() {
                i += 1;
            }
            if i + 1 < chars.len() && chars[i] == '.' && chars[i + 1].is_ascii_digit() {
                i += 1;
                while i < chars.len() && chars[i].is_ascii_digit() {
                    i += 1;
                }
            }
            let text: String = chars[start..i].iter().take(24).collect();
            if let Ok(v) = text.parse::<f64>() {
                out.push(Tok::Num(v));
            }
        } else {
            i += 1;
        }
    }
    out
}

fn is_word(t: Option<&Tok>, words: &[&str]) -> bool {
    matches!(t, Some(Tok::Word(w)) if words.contains(&w.as_str()))
}

fn num(t: Option<&Tok>) -> Option<f64> {
    match t {
        Some(Tok::Num(v)) => Some(*v),
        _ => None,
    }
}

fn index(v: f64) -> Option<usize> {
    (v >= 0.0 && v.fract() == 0.0 && v < 1e9).then_some(v as usize)
}

/// Cleaned, non-empty lines.
fn lines(text: &str) -> Vec<String> {
    text.lines()
        .map(clean_line)
        .filter(|l| !l.is_empty())
        .collect()
}

/// The text after the first `:` of a line, when the part before it is a short label.
fn after_label(line: &str) -> Option<(&str, &str)> {
    let (label, rest) = line.split_once(':')?;
    (label.chars().count() <= 40).then_some((label.trim(), rest.trim()))
}

fn trim_answer(s: &str) -> String {
    s.trim()
        .trim_matches(|c: char| c == '"' || c == '\'' || c == '*' || c == '_')
        .trim()
        .to_owned()
}

/// The text after a `Reason:` / `Explanation:` label anywhere in the answer.
fn labelled(lines: &[String], labels: &[&str]) -> Option<String> {
    lines.iter().find_map(|l| {
        let (label, rest) = after_label(l)?;
        let toks = tokens(label);
        let hit = toks.iter().any(|t| is_word(Some(t), labels));
        (hit && !rest.is_empty()).then(|| trim_answer(rest))
    })
}

fn reason_of(lines: &[String]) -> String {
    labelled(
        lines,
        &["reason", "reasoning", "explanation", "why", "rationale"],
    )
    .unwrap_or_default()
}

/// A stated confidence in [0, 100]: `Confidence: 85`, `confidence 0.85`, `85%`.
fn confidence_of(lines: &[String]) -> Option<f32> {
    for l in lines {
        let toks = tokens(l);
        for (i, t) in toks.iter().enumerate() {
            if is_word(Some(t), &["confidence", "confident"]) {
                for t2 in toks.iter().skip(i + 1).take(4) {
                    if let Tok::Num(v) = t2 {
                        let v = if *v <= 1.0 && v.fract() != 0.0 {
                            v * 100.0
                        } else {
                            *v
                        };
                        return Some(v.clamp(0.0, 100.0) as f32);
                    }
                }
            }
        }
    }
    None
}

// ---------------------------------------------------------------------------------------------
// Potential

fn rating_word(toks: &[Tok]) -> Option<Rating> {
    toks.iter().find_map(|t| match t {
        Tok::Word(w) => match w.as_str() {
            "high" | "higher" | "strong" => Some(Rating::High),
            "medium" | "moderate" | "med" | "mid" | "average" => Some(Rating::Medium),
            "low" | "lower" | "weak" | "none" => Some(Rating::Low),
            _ => None,
        },
        Tok::Num(_) => None,
    })
}

/// Parses a potential answer (ratings + score, METHOD.md §6).
///
/// # Errors
/// [`ParseError`] when no score in [1, 5] can be found.
pub fn parse_potential(text: &str) -> Result<PotentialAnswer, ParseError> {
    let mut ans = PotentialAnswer {
        semantic: None,
        explore: None,
        goal: None,
        score: f32::NAN,
        reason: String::new(),
    };
    let all = lines(text);
    for line in &all {
        for seg in line.split([',', ';', '|', '{', '}']) {
            let (label, value) = after_label(seg).unwrap_or((seg, seg));
            let lt = tokens(label);
            let vt = tokens(value);
            let has = |ws: &[&str]| lt.iter().any(|t| is_word(Some(t), ws));
            let sem = has(&["semantic", "semantics", "richness"]);
            let exp = has(&["explorability", "explorable", "exploration", "explore"]);
            let goal = has(&["goal", "relevance", "relevant"]);
            if (sem || exp || goal)
                && let Some(r) = rating_word(&vt)
            {
                if sem && ans.semantic.is_none() {
                    ans.semantic = Some(r);
                } else if exp && !sem && ans.explore.is_none() {
                    ans.explore = Some(r);
                } else if goal && !sem && !exp && ans.goal.is_none() {
                    ans.goal = Some(r);
                }
                continue;
            }
            if ans.score.is_nan()
                && has(&["score", "overall", "potential", "rating", "total"])
                && let Some(v) = vt.iter().find_map(|t| num(Some(t)))
            {
                ans.score = v.clamp(1.0, 5.0) as f32;
            }
        }
    }
    if ans.score.is_nan() {
        return Err(err(
            "potential answer has no overall score",
            "The overall potential score is missing. End with a line `Score: <number from 1.0 to 5.0>`.",
        ));
    }
    ans.reason = reason_of(&all);
    Ok(ans)
}

// ---------------------------------------------------------------------------------------------
// Prefilter

fn norm_class(s: &str) -> String {
    let words: Vec<String> = tokens(s)
        .into_iter()
        .filter_map(|t| match t {
            Tok::Word(w) => Some(w),
            Tok::Num(_) => None,
        })
        .collect();
    words.join(" ")
}

fn singular(s: &str) -> &str {
    s.strip_suffix("es")
        .filter(|b| b.ends_with("sh") || b.ends_with("ch") || b.ends_with('x'))
        .or_else(|| s.strip_suffix('s'))
        .unwrap_or(s)
}

/// Parses a class-prefilter answer: the known classes it names, in its order, deduplicated,
/// at most `top_k`. Numbering, bullets, commas and plural forms are accepted; names that are not
/// in `classes` are ignored.
///
/// # Errors
/// [`ParseError`] when it names none of `classes`.
pub fn parse_prefilter(
    text: &str,
    classes: &[String],
    top_k: usize,
) -> Result<Vec<String>, ParseError> {
    let known: Vec<(String, &String)> = classes.iter().map(|c| (norm_class(c), c)).collect();
    let mut out: Vec<String> = Vec::new();
    for line in lines(text) {
        let body = after_label(&line)
            .filter(|(l, _)| {
                let t = tokens(l);
                t.iter().any(|t| {
                    is_word(
                        Some(t),
                        &[
                            "classes", "answer", "ranking", "ranked", "relevant", "list", "top",
                        ],
                    )
                })
            })
            .map_or(line.as_str(), |(_, r)| r);
        for item in body.split([',', ';', '|', '/']) {
            let n = norm_class(item);
            if n.is_empty() {
                continue;
            }
            let hit = known
                .iter()
                .find(|(k, _)| *k == n || singular(&n) == k.as_str() || singular(k) == singular(&n))
                .or_else(|| {
                    // "1. sofa - most relevant" : a known class as a whole-word prefix.
                    known
                        .iter()
                        .filter(|(k, _)| !k.is_empty() && n.starts_with(&format!("{k} ")))
                        .max_by_key(|(k, _)| k.len())
                });
            if let Some((_, orig)) = hit
                && !out.iter().any(|o| o == *orig)
            {
                out.push((*orig).clone());
            }
        }
    }
    if out.is_empty() {
        return Err(err(
            "prefilter answer names none of the listed classes",
            "Name classes only from the given list, one per line, most relevant first.",
        ));
    }
    out.truncate(top_k.max(1));
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Decisions

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum RawChoice {
    Object(usize, usize),
    Snapshot(usize),
    Frontier(usize),
}

const SNAP: &[&str] = &["snapshot", "snapshots", "snap", "memory"];
const OBJ: &[&str] = &["object", "objects", "obj", "item"];
const FRONT: &[&str] = &["frontier", "frontiers"];

/// Every choice mentioned in a line, in order, with the token index where it starts.
fn choices_in(toks: &[Tok]) -> Vec<(usize, RawChoice)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < toks.len() {
        if is_word(toks.get(i), SNAP)
            && let Some(s) = num(toks.get(i + 1)).and_then(index)
        {
            if is_word(toks.get(i + 2), OBJ)
                && let Some(o) = num(toks.get(i + 3)).and_then(index)
            {
                out.push((i, RawChoice::Object(s, o)));
                i += 4;
                continue;
            }
            // "Snapshot 2 and Object 1"
            if is_word(toks.get(i + 2), &["and", "with"])
                && is_word(toks.get(i + 3), OBJ)
                && let Some(o) = num(toks.get(i + 4)).and_then(index)
            {
                out.push((i, RawChoice::Object(s, o)));
                i += 5;
                continue;
            }
            out.push((i, RawChoice::Snapshot(s)));
            i += 2;
            continue;
        }
        if is_word(toks.get(i), FRONT)
            && let Some(f) = num(toks.get(i + 1)).and_then(index)
        {
            out.push((i, RawChoice::Frontier(f)));
            i += 2;
            continue;
        }
        i += 1;
    }
    out
}

/// A line's tokens and the choices found in it.
type LineChoices = (Vec<Tok>, Vec<(usize, RawChoice)>);

const LEAD: &[&str] = &[
    "answer", "final", "choice", "decision", "my", "i", "choose", "select", "pick", "selected",
    "chosen", "go", "to", "the", "option", "is", "will", "explore",
];

/// The line index and choice the model commits to: a line that starts with a choice (after
/// labels like `Answer:`) wins; then the last line that announces an answer; then the first
/// choice anywhere.
fn find_choice(all: &[String]) -> Option<(usize, RawChoice)> {
    let per_line: Vec<LineChoices> = all
        .iter()
        .map(|l| {
            let t = tokens(l);
            let c = choices_in(&t);
            (t, c)
        })
        .collect();
    for (li, (toks, cs)) in per_line.iter().enumerate() {
        if let Some((start, c)) = cs.first()
            && toks[..*start].iter().all(|t| is_word(Some(t), LEAD))
        {
            return Some((li, *c));
        }
    }
    let announce = [
        "answer", "choice", "choose", "select", "decision", "pick", "chosen",
    ];
    for (li, (toks, cs)) in per_line.iter().enumerate().rev() {
        if let Some((_, c)) = cs.last()
            && toks.iter().any(|t| is_word(Some(t), &announce))
        {
            return Some((li, *c));
        }
    }
    per_line
        .iter()
        .enumerate()
        .find_map(|(li, (_, cs))| cs.first().map(|(_, c)| (li, *c)))
}

fn range_note(objects_per_snapshot: &[usize], n_frontiers: usize) -> String {
    let snaps = match objects_per_snapshot.len() {
        0 => "there are no snapshots".to_owned(),
        n => format!("snapshots are numbered 0 to {}", n - 1),
    };
    let fronts = match n_frontiers {
        0 => "there are no frontiers".to_owned(),
        n => format!("frontiers 0 to {}", n - 1),
    };
    format!("{snaps} and {fronts}.")
}

/// Parses a GOAT decision (`Snapshot i, Object j` or `Frontier i`, confidence, reason).
/// `objects_per_snapshot[i]` is the number of objects listed under snapshot `i`.
///
/// # Errors
/// [`ParseError`] for no choice, a snapshot without an object, or an index out of range.
pub fn parse_decision_goat(
    text: &str,
    objects_per_snapshot: &[usize],
    n_frontiers: usize,
) -> Result<GoatDecision, ParseError> {
    let all = lines(text);
    let Some((_, raw)) = find_choice(&all) else {
        return Err(err(
            "decision answer names no snapshot or frontier",
            "Start your answer with exactly `Snapshot i, Object j` or `Frontier i`.",
        ));
    };
    let choice = match raw {
        RawChoice::Object(s, o) => {
            let Some(&n_obj) = objects_per_snapshot.get(s) else {
                return Err(err(
                    format!("snapshot {s} out of range"),
                    format!(
                        "There is no Snapshot {s}: {}",
                        range_note(objects_per_snapshot, n_frontiers)
                    ),
                ));
            };
            if o >= n_obj {
                return Err(err(
                    format!("object {o} out of range in snapshot {s}"),
                    format!(
                        "Snapshot {s} has no Object {o}: its objects are numbered 0 to {}.",
                        n_obj.saturating_sub(1)
                    ),
                ));
            }
            GoatChoice::Object {
                snapshot: s,
                object: o,
            }
        }
        RawChoice::Snapshot(s) => {
            return Err(err(
                format!("snapshot {s} chosen without an object"),
                format!("Name the object too, as `Snapshot {s}, Object j`."),
            ));
        }
        RawChoice::Frontier(f) => {
            if f >= n_frontiers {
                return Err(err(
                    format!("frontier {f} out of range"),
                    format!(
                        "There is no Frontier {f}: {}",
                        range_note(objects_per_snapshot, n_frontiers)
                    ),
                ));
            }
            GoatChoice::Frontier(f)
        }
    };
    Ok(GoatDecision {
        choice,
        confidence: confidence_of(&all),
        reason: reason_of(&all),
    })
}

/// Parses an A-EQA decision (`Snapshot i` + `Answer: ...`, or `Frontier i`).
///
/// # Errors
/// [`ParseError`] for no choice, an index out of range, or a snapshot without an answer.
pub fn parse_decision_eqa(
    text: &str,
    n_snapshots: usize,
    n_frontiers: usize,
) -> Result<EqaDecision, ParseError> {
    let all = lines(text);
    let Some((li, raw)) = find_choice(&all) else {
        return Err(err(
            "decision answer names no snapshot or frontier",
            "Start your answer with `Snapshot i` (then `Answer: ...`) or `Frontier i`.",
        ));
    };
    let sizes = vec![1; n_snapshots];
    let choice = match raw {
        RawChoice::Snapshot(s) | RawChoice::Object(s, _) => {
            if s >= n_snapshots {
                return Err(err(
                    format!("snapshot {s} out of range"),
                    format!(
                        "There is no Snapshot {s}: {}",
                        range_note(&sizes, n_frontiers)
                    ),
                ));
            }
            let Some(answer) = eqa_answer(&all, li) else {
                return Err(err(
                    format!("snapshot {s} chosen without an answer"),
                    "After `Snapshot i`, give the answer to the question on the next line as `Answer: ...`.",
                ));
            };
            EqaChoice::Snapshot {
                snapshot: s,
                answer,
            }
        }
        RawChoice::Frontier(f) => {
            if f >= n_frontiers {
                return Err(err(
                    format!("frontier {f} out of range"),
                    format!(
                        "There is no Frontier {f}: {}",
                        range_note(&sizes, n_frontiers)
                    ),
                ));
            }
            EqaChoice::Frontier(f)
        }
    };
    Ok(EqaDecision {
        choice,
        confidence: confidence_of(&all),
        reason: reason_of(&all),
    })
}

fn eqa_answer(all: &[String], choice_line: usize) -> Option<String> {
    // 1. An `Answer:` line whose value is not itself the choice.
    for l in all {
        if let Some((label, rest)) = after_label(l) {
            let lt = tokens(label);
            if lt.iter().any(|t| is_word(Some(t), &["answer"]))
                && !lt
                    .iter()
                    .any(|t| is_word(Some(t), &["final"]) && rest.is_empty())
                && !rest.is_empty()
                && choices_in(&tokens(rest)).is_empty()
            {
                return Some(trim_answer(rest)).filter(|a| !a.is_empty());
            }
        }
    }
    // 2. Text after the choice on its own line ("Snapshot 2: the sofa is blue").
    let line = all.get(choice_line)?;
    if let Some((_, rest)) = after_label(line)
        && !rest.is_empty()
        && choices_in(&tokens(rest)).is_empty()
    {
        return Some(trim_answer(rest)).filter(|a| !a.is_empty());
    }
    // 3. The next line that is not a confidence/reason line.
    all.iter().skip(choice_line + 1).find_map(|l| {
        let lt = tokens(after_label(l).map_or(l.as_str(), |(lab, _)| lab));
        let skip = lt.iter().any(|t| {
            is_word(
                Some(t),
                &[
                    "confidence",
                    "reason",
                    "reasoning",
                    "explanation",
                    "confident",
                ],
            )
        });
        (!skip)
            .then(|| trim_answer(after_label(l).map_or(l.as_str(), |(_, r)| r)))
            .filter(|a| !a.is_empty())
    })
}

// ---------------------------------------------------------------------------------------------
// Validate

fn verdict_word(t: &Tok) -> Option<Verdict> {
    match t {
        Tok::Word(w) => match w.as_str() {
            "confirm" | "confirmed" | "confirms" | "confirmation" => Some(Verdict::Confirm),
            "reject" | "rejected" | "rejects" | "rejection" => Some(Verdict::Reject),
            _ => None,
        },
        Tok::Num(_) => None,
    }
}

const NEGATION: &[&str] = &[
    "not", "cannot", "can", "t", "don", "dont", "no", "never", "won",
];

/// Parses a CONFIRM / REJECT verdict with its reason.
///
/// # Errors
/// [`ParseError`] when no verdict can be found.
pub fn parse_validate(text: &str) -> Result<Validation, ParseError> {
    let all = lines(text);
    let labels = [
        "verdict", "answer", "decision", "final", "result", "my", "i",
    ];
    // 1. A line that leads with a verdict (after a label).
    let mut verdict = all.iter().find_map(|l| {
        let toks = tokens(l);
        let first = toks.iter().position(|t| !is_word(Some(t), &labels))?;
        verdict_word(&toks[first])
    });
    // 2. Upper-case CONFIRM / REJECT anywhere, when only one of them appears.
    if verdict.is_none() {
        let up_c = text.contains("CONFIRM");
        let up_r = text.contains("REJECT");
        if up_c != up_r {
            verdict = Some(if up_c {
                Verdict::Confirm
            } else {
                Verdict::Reject
            });
        }
    }
    // 3. The first non-negated verdict word.
    if verdict.is_none() {
        'outer: for l in &all {
            let toks = tokens(l);
            for (i, t) in toks.iter().enumerate() {
                if let Some(v) = verdict_word(t) {
                    let negated = toks[i.saturating_sub(2)..i]
                        .iter()
                        .any(|p| is_word(Some(p), NEGATION));
                    if !negated {
                        verdict = Some(v);
                        break 'outer;
                    }
                }
            }
        }
    }
    let Some(verdict) = verdict else {
        return Err(err(
            "validation answer has no CONFIRM or REJECT",
            "Answer with CONFIRM or REJECT on the first line, then `Reason: ...`.",
        ));
    };
    let mut reason = reason_of(&all);
    if reason.is_empty() {
        reason = all.iter().skip(1).cloned().collect::<Vec<_>>().join(" ");
    }
    Ok(Validation { verdict, reason })
}

// ---------------------------------------------------------------------------------------------
// Judge

/// Parses an answer-judge mark (an integer 1–5).
///
/// # Errors
/// [`ParseError`] when no mark is found or it is out of range.
pub fn parse_judge(text: &str) -> Result<u8, ParseError> {
    let all = lines(text);
    let labels = ["mark", "score", "rating", "grade", "your", "final"];
    let mut found: Option<f64> = None;
    for l in &all {
        let toks = tokens(l);
        if let Some(i) = toks.iter().position(|t| is_word(Some(t), &labels))
            && let Some(v) = toks.iter().skip(i + 1).find_map(|t| num(Some(t)))
        {
            found = Some(v);
            break;
        }
    }
    if found.is_none() {
        // A bare number leading the answer ("4", "4/5", "**4**.").
        found = all.first().and_then(|l| num(tokens(l).first()));
    }
    if found.is_none() {
        let ints: Vec<f64> = all
            .iter()
            .flat_map(|l| tokens(l))
            .filter_map(|t| num(Some(&t)))
            .filter(|v| (1.0..=5.0).contains(v) && v.fract() == 0.0)
            .collect();
        if let Some(first) = ints.first()
            && ints.iter().all(|v| v == first)
        {
            found = Some(*first);
        }
    }
    match found {
        Some(v) if (1.0..=5.0).contains(&v) && v.fract() == 0.0 => Ok(v as u8),
        Some(v) => Err(err(
            format!("judge mark {v} is not an integer from 1 to 5"),
            "The mark must be a whole number from 1 to 5. Answer as `Mark: <1-5>`.",
        )),
        None => Err(err(
            "judge answer has no mark",
            "Give your mark as `Mark: <1-5>` on the first line.",
        )),
    }
}

// ---------------------------------------------------------------------------------------------
// Blind answer

/// Parses a blind answer: the text after an `Answer:` label, or else the last line of the
/// answer (a preamble comes first, the answer last). Quotes and emphasis are trimmed.
///
/// # Errors
/// [`ParseError`] when the answer is empty.
pub fn parse_blind_answer(text: &str) -> Result<String, ParseError> {
    let all = lines(text);
    let answer = labelled(&all, &["answer"]).or_else(|| {
        all.last()
            .map(|l| trim_answer(after_label(l).map_or(l.as_str(), |(_, rest)| rest)))
    });
    match answer.filter(|a| !a.is_empty()) {
        Some(a) => Ok(a),
        None => Err(err(
            "blind answer is empty",
            "Give your best guess as `Answer: <a short answer>`.",
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn classes() -> Vec<String> {
        ["sofa", "kitchen_counter", "tv", "bed", "box", "chair"]
            .iter()
            .map(|s| s.to_string())
            .collect()
    }

    #[test]
    fn potential_corpus() {
        type Case = (
            &'static str,
            Option<Rating>,
            Option<Rating>,
            Option<Rating>,
            f32,
        );
        let corpus: &[Case] = &[
            (
                "Semantic richness: High\nExplorability: Medium\nGoal relevance: Low\nScore: 3.5\nReason: a hallway",
                Some(Rating::High),
                Some(Rating::Medium),
                Some(Rating::Low),
                3.5,
            ),
            (
                "Sure! Here is my assessment.\n\n**Semantic Richness:** High\n**Explorability:** high\n**Goal Relevance:** MEDIUM\n\n**Overall Potential Score:** 4.2/5\n\n**Explanation:** The open door...",
                Some(Rating::High),
                Some(Rating::High),
                Some(Rating::Medium),
                4.2,
            ),
            (
                "1. Semantic richness - Low.\n2. Explorability - Low.\n3. Goal relevance - Low.\nOverall score: 1.0.",
                Some(Rating::Low),
                Some(Rating::Low),
                Some(Rating::Low),
                1.0,
            ),
            (
                "{\"semantic_richness\": \"Medium\", \"explorability\": \"High\", \"goal_relevance\": \"High\", \"score\": 4.5, \"reason\": \"kitchen ahead\"}",
                Some(Rating::Medium),
                Some(Rating::High),
                Some(Rating::High),
                4.5,
            ),
            (
                "Semantic richness: moderate; Explorability: low; Goal relevance: high; Potential score (1.0-5.0): 3.8",
                Some(Rating::Medium),
                Some(Rating::Low),
                Some(Rating::High),
                3.8,
            ),
            (
                "Score: 7\nGoal relevance: High",
                None,
                None,
                Some(Rating::High),
                5.0,
            ),
            ("### Score\nPotential score: 2", None, None, None, 2.0),
        ];
        for (text, s, e, g, score) in corpus {
            let a = parse_potential(text).unwrap_or_else(|e| panic!("{text}: {e}"));
            assert_eq!((a.semantic, a.explore, a.goal), (*s, *e, *g), "{text}");
            assert!((a.score - score).abs() < 1e-6, "{text}: {}", a.score);
        }
        let a = parse_potential(corpus[0].0).unwrap();
        assert_eq!(a.reason, "a hallway");
        assert_eq!(Rating::value_or_default(None), 3.0);
        let e = parse_potential("Semantic richness: High\nGoal relevance: High").unwrap_err();
        assert!(e.note.contains("Score"), "{e:?}");
        assert!(parse_potential("I cannot see anything.").is_err());
    }

    #[test]
    fn potential_range_label_with_colon_after_range_takes_the_value() {
        // "Potential score (1-5): 3.8" — the label is before the colon.
        let a = parse_potential("Potential score (1-5): 3.8").unwrap();
        assert!((a.score - 3.8).abs() < 1e-6);
    }

    #[test]
    fn prefilter_corpus() {
        let c = classes();
        let cases: &[(&str, &[&str])] = &[
            ("1. sofa\n2. tv\n3. chair", &["sofa", "tv", "chair"]),
            ("sofa, TV, chairs", &["sofa", "tv", "chair"]),
            (
                "Here are the most relevant classes:\n- **Kitchen counter**\n- Boxes\n- spaceship\n- sofa.",
                &["kitchen_counter", "box", "sofa"],
            ),
            ("Ranked classes: bed, bed, sofa", &["bed", "sofa"]),
            ("1) sofa - it is big\n2) tv (maybe)", &["sofa", "tv"]),
        ];
        for (text, want) in cases {
            let got = parse_prefilter(text, &c, 10).unwrap_or_else(|e| panic!("{text}: {e}"));
            assert_eq!(
                got,
                want.iter().map(|s| s.to_string()).collect::<Vec<_>>(),
                "{text}"
            );
        }
        assert_eq!(parse_prefilter("sofa, tv, bed", &c, 2).unwrap().len(), 2);
        assert!(parse_prefilter("none of them", &c, 10).is_err());
    }

    #[test]
    fn goat_decision_corpus() {
        let objs = [2usize, 3, 1];
        let cases: &[(&str, GoatChoice, Option<f32>)] = &[
            (
                "Snapshot 1, Object 2\nReason: a sofa",
                GoatChoice::Object {
                    snapshot: 1,
                    object: 2,
                },
                None,
            ),
            (
                "**Frontier 3**\nConfidence: 70\nReason: unexplored",
                GoatChoice::Frontier(3),
                Some(70.0),
            ),
            ("frontier 0.", GoatChoice::Frontier(0), None),
            (
                "Based on the images, the bed is likely near Frontier 1. However, Snapshot 0 shows a chair.\n\nFinal answer: Snapshot 0, Object 1\nConfidence: 0.85",
                GoatChoice::Object {
                    snapshot: 0,
                    object: 1,
                },
                Some(85.0),
            ),
            (
                "Answer: SNAPSHOT 2 OBJECT 0",
                GoatChoice::Object {
                    snapshot: 2,
                    object: 0,
                },
                None,
            ),
            (
                "I choose Frontier2 because it leads to a kitchen.",
                GoatChoice::Frontier(2),
                None,
            ),
            (
                "Looking at Frontier 0 and Frontier 1, the second looks better.\nMy choice is Frontier 1.",
                GoatChoice::Frontier(1),
                None,
            ),
            (
                "Snapshot 1 and Object 0",
                GoatChoice::Object {
                    snapshot: 1,
                    object: 0,
                },
                None,
            ),
            (
                "`Snapshot 1, Object 1` (confidence 90%)",
                GoatChoice::Object {
                    snapshot: 1,
                    object: 1,
                },
                Some(90.0),
            ),
        ];
        for (text, want, conf) in cases {
            let d = parse_decision_goat(text, &objs, 4).unwrap_or_else(|e| panic!("{text}: {e}"));
            assert_eq!(d.choice, *want, "{text}");
            assert_eq!(d.confidence, *conf, "{text}");
        }
        let e = parse_decision_goat("Snapshot 5, Object 0", &objs, 4).unwrap_err();
        assert!(
            e.note.contains("Snapshot 5") && e.note.contains("0 to 2"),
            "{e:?}"
        );
        let e = parse_decision_goat("Snapshot 0, Object 2", &objs, 4).unwrap_err();
        assert!(e.note.contains("0 to 1"), "{e:?}");
        let e = parse_decision_goat("Snapshot 1", &objs, 4).unwrap_err();
        assert!(e.note.contains("Object"), "{e:?}");
        assert!(parse_decision_goat("Frontier 4", &objs, 4).is_err());
        assert!(parse_decision_goat("I'd explore the kitchen.", &objs, 4).is_err());
        assert!(parse_decision_goat("", &[], 0).is_err());
    }

    #[test]
    fn eqa_decision_corpus() {
        let d = parse_decision_eqa(
            "Snapshot 1\nAnswer: The sofa is blue.\nConfidence: 80",
            2,
            2,
        )
        .unwrap();
        assert_eq!(
            d.choice,
            EqaChoice::Snapshot {
                snapshot: 1,
                answer: "The sofa is blue.".into()
            }
        );
        assert_eq!(d.confidence, Some(80.0));
        let d = parse_decision_eqa("**Snapshot 0**: two chairs", 1, 0).unwrap();
        assert_eq!(
            d.choice,
            EqaChoice::Snapshot {
                snapshot: 0,
                answer: "two chairs".into()
            }
        );
        let d = parse_decision_eqa("Answer: Snapshot 0\nIt is in the kitchen", 1, 0).unwrap();
        assert_eq!(
            d.choice,
            EqaChoice::Snapshot {
                snapshot: 0,
                answer: "It is in the kitchen".into()
            }
        );
        let d = parse_decision_eqa("Frontier 1\nReason: the bedroom is there", 1, 2).unwrap();
        assert_eq!(d.choice, EqaChoice::Frontier(1));
        assert_eq!(d.reason, "the bedroom is there");
        assert!(parse_decision_eqa("Snapshot 0\nConfidence: 50", 1, 0).is_err());
        assert!(parse_decision_eqa("Snapshot 3\nAnswer: x", 1, 0).is_err());
    }

    #[test]
    fn validate_corpus() {
        let cases: &[(&str, Verdict)] = &[
            ("CONFIRM\nReason: it is a bed", Verdict::Confirm),
            (
                "**REJECT**. The object is a chair, not a sofa.",
                Verdict::Reject,
            ),
            ("Verdict: confirm.", Verdict::Confirm),
            (
                "After checking the image, I would REJECT this choice.",
                Verdict::Reject,
            ),
            (
                "I cannot confirm this is the right one; reject.",
                Verdict::Reject,
            ),
            ("Confirmed - the colour matches.", Verdict::Confirm),
        ];
        for (text, want) in cases {
            let v = parse_validate(text).unwrap_or_else(|e| panic!("{text}: {e}"));
            assert_eq!(v.verdict, *want, "{text}");
        }
        assert_eq!(parse_validate(cases[0].0).unwrap().reason, "it is a bed");
        assert!(parse_validate("Maybe.").is_err());
    }

    #[test]
    fn judge_corpus() {
        for (t, m) in [
            ("Mark: 4", 4u8),
            ("**5**", 5),
            ("Your mark: 3/5. The answer is partly right.", 3),
            ("I would give this a score of 2.", 2),
            ("The answer matches. 5", 5),
            ("4.0", 4),
        ] {
            assert_eq!(
                parse_judge(t).unwrap_or_else(|e| panic!("{t}: {e}")),
                m,
                "{t}"
            );
        }
        assert!(parse_judge("Mark: 7").unwrap_err().note.contains("1 to 5"));
        assert!(parse_judge("no idea").is_err());
        assert!(parse_judge("Mark: 2.5").is_err());
    }

    #[test]
    fn blind_answer_corpus() {
        for (t, a) in [
            ("Answer: In the kitchen", "In the kitchen"),
            ("**Answer:** Two", "Two"),
            ("Sure! Here is my guess.\nAnswer: \"Yes\"", "Yes"),
            ("ANSWER: WOOD", "WOOD"),
            ("Probably the living room", "Probably the living room"),
            ("I cannot see the house.\nMy guess: white", "white"),
        ] {
            assert_eq!(
                parse_blind_answer(t).unwrap_or_else(|e| panic!("{t}: {e}")),
                a,
                "{t}"
            );
        }
        assert!(parse_blind_answer("").is_err());
        assert!(
            parse_blind_answer("Answer:")
                .unwrap_err()
                .note
                .contains("Answer:")
        );
        assert!(parse_blind_answer("**  **").is_err());
    }

    fn decorate(core: &str, style: u8, preamble: bool) -> String {
        let c = match style % 4 {
            0 => core.to_owned(),
            1 => format!("**{core}**"),
            2 => core.to_uppercase(),
            _ => format!("{core}."),
        };
        if preamble {
            format!("Sure, here is my answer.\n{c}")
        } else {
            c
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn parsers_never_panic(s in "\\PC{0,300}") {
            let _ = parse_potential(&s);
            let _ = parse_prefilter(&s, &classes(), 10);
            let _ = parse_decision_goat(&s, &[1, 2], 3);
            let _ = parse_decision_eqa(&s, 2, 2);
            let _ = parse_validate(&s);
            let _ = parse_judge(&s);
            let _ = parse_blind_answer(&s);
        }

        #[test]
        fn parsers_never_panic_on_answer_like_text(
            parts in proptest::collection::vec(prop_oneof![
                Just("Snapshot ".to_owned()), Just("Frontier ".to_owned()), Just("Object ".to_owned()),
                Just(", ".to_owned()), Just("\n".to_owned()), Just(":".to_owned()), Just("**".to_owned()),
                Just("Score".to_owned()), Just("CONFIRM".to_owned()), Just("Confidence ".to_owned()),
                "[0-9]{1,25}", "[0-9]\\.[0-9]{0,3}", "\\PC{0,8}",
            ], 0..30)
        ) {
            let s: String = parts.concat();
            let _ = parse_potential(&s);
            let _ = parse_prefilter(&s, &classes(), 3);
            let _ = parse_decision_goat(&s, &[1, 2], 3);
            let _ = parse_decision_eqa(&s, 2, 2);
            let _ = parse_validate(&s);
            let _ = parse_judge(&s);
            let _ = parse_blind_answer(&s);
        }

        #[test]
        fn decorated_goat_choices_parse(s in 0usize..3, o in 0usize..3, f in 0usize..4,
                                        frontier in any::<bool>(), style in 0u8..4, pre in any::<bool>()) {
            let objs = [3usize, 3, 3];
            let (core, want) = if frontier {
                (format!("Frontier {f}"), GoatChoice::Frontier(f))
            } else {
                (format!("Snapshot {s}, Object {o}"), GoatChoice::Object { snapshot: s, object: o })
            };
            let text = format!("{}\nReason: because", decorate(&core, style, pre));
            prop_assert_eq!(parse_decision_goat(&text, &objs, 4).unwrap().choice, want);
        }

        #[test]
        fn decorated_potentials_parse(a in 0usize..3, b in 0usize..3, c in 0usize..3,
                                      score10 in 10u32..=50, style in 0u8..4, pre in any::<bool>()) {
            let r = [Rating::Low, Rating::Medium, Rating::High];
            let score = score10 as f32 / 10.0;
            let text = format!(
                "{}\n{}\n{}\n{}",
                decorate(&format!("Semantic richness: {}", r[a]), style, pre),
                decorate(&format!("Explorability: {}", r[b]), style, false),
                decorate(&format!("Goal relevance: {}", r[c]), style, false),
                decorate(&format!("Score: {score:.1}"), style, false),
            );
            let p = parse_potential(&text).unwrap();
            prop_assert_eq!((p.semantic, p.explore, p.goal), (Some(r[a]), Some(r[b]), Some(r[c])));
            prop_assert!((p.score - score).abs() < 1e-4);
        }

        #[test]
        fn decorated_verdicts_and_marks_parse(confirm in any::<bool>(), mark in 1u8..=5,
                                              style in 0u8..4, pre in any::<bool>()) {
            let core = if confirm { "CONFIRM" } else { "REJECT" };
            let v = parse_validate(&decorate(core, style, pre)).unwrap().verdict;
            prop_assert_eq!(v, if confirm { Verdict::Confirm } else { Verdict::Reject });
            let m = parse_judge(&decorate(&format!("Mark: {mark}"), style, pre)).unwrap();
            prop_assert_eq!(m, mark);
        }
    }
}
