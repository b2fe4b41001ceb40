//! Wire requests rebuilt or refused in process.

use super::*;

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
pub(super) fn valid_bodies() -> Vec<Value> {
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

/// Pre-order indices of the nodes `pick` accepts, found in one walk.
fn indices(v: &Value, pick: &dyn Fn(&Value) -> bool, next: &mut usize, out: &mut Vec<usize>) {
    if pick(v) {
        out.push(*next);
    }
    *next += 1;
    match v {
        Value::Array(a) => a.iter().for_each(|c| indices(c, pick, next, out)),
        Value::Object(o) => o.values().for_each(|c| indices(c, pick, next, out)),
        _ => {}
    }
}

/// Edits the first node `pick` accepts at or after pre-order index `nth % n` (wrapping round),
/// if there is one. One walk to find it and one to edit it: re-walking the document from the
/// root for every candidate made a grown body's edits quadratic (minutes for one input).
fn edit_first(
    v: &mut Value,
    nth: usize,
    pick: &dyn Fn(&Value) -> bool,
    f: &mut dyn FnMut(&mut Value),
) {
    let n = count_nodes(v);
    let mut found = Vec::new();
    indices(v, pick, &mut 0, &mut found);
    let from = nth % n;
    let chosen = found.iter().find(|&&i| i >= from).or(found.first());
    if let Some(&i) = chosen {
        let mut at = i;
        visit(v, &mut at, f);
    }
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
            edit_first(v, *nth, &Value::is_object, &mut |node| {
                if let Value::Object(o) = node {
                    o.insert(key.clone(), Value::from(1));
                }
            });
        }
        JsonEdit::Grow { nth, times } => {
            let non_empty = |node: &Value| node.as_array().is_some_and(|a| !a.is_empty());
            edit_first(v, *nth, &non_empty, &mut |node| {
                let bytes = serde_json::to_string(&*node).map_or(usize::MAX, |t| t.len());
                if let Value::Array(a) = node {
                    let copy = a.clone();
                    for _ in 1..grown_times(*times, bytes) {
                        a.extend(copy.iter().cloned());
                    }
                }
            });
        }
    }
}

/// A near-miss body: a valid one with JSON edits, then maybe a byte-level edit of its text.
#[derive(Clone, Debug)]
pub(super) struct NearMiss {
    body: usize,
    edits: Vec<JsonEdit>,
    text_edit: Option<Mutation>,
}

pub(super) fn near_miss() -> impl Strategy<Value = NearMiss> {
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

pub(super) fn near_miss_bytes(bodies: &[Value], m: &NearMiss) -> Vec<u8> {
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

pub(super) fn sur_cfg() -> SurrogateConfig {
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
