//! Answer parsers on arbitrary bytes and near-miss answers.

use super::*;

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
