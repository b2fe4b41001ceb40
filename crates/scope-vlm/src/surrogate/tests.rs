//! Tests of the surrogate: answers per call kind, noise profiles, determinism, latency and
//! faults.

use super::validate::token_f1;
use super::*;
#[cfg(feature = "io")]
use crate::backend::VlmBackend;
use crate::parse::*;
use crate::prompt::*;
use crate::request::{Image, Sampling, VisibleInstance};
use scope_core::InstanceId;
use scope_core::config::NoiseProfileKind;
use std::sync::Arc;

fn cfg(profile: NoiseProfileKind) -> SurrogateConfig {
    SurrogateConfig {
        profile,
        time_scale: 1.0,
        ..SurrogateConfig::default()
    }
}

fn img(id: u64, visible: &[(u32, &str, f32)], room: Option<&str>) -> Arc<Image> {
    Arc::new(
        Image::reference(ImageId(id)).with_grounding(
            visible
                .iter()
                .map(|(i, c, s)| VisibleInstance {
                    id: InstanceId(*i),
                    category: (*c).into(),
                    pixel_share: *s,
                })
                .collect(),
            room.map(str::to_owned),
        ),
    )
}

fn set() -> PromptSet {
    PromptSet::embedded().unwrap()
}

fn goat(goal: Goal) -> DecisionGoatPrompt {
    DecisionGoatPrompt {
        goal,
        forward: None,
        snapshots: vec![SnapshotView {
            image: img(1, &[(3, "sofa", 0.2), (4, "bed", 0.1)], Some("bedroom")),
            objects: vec![
                SnapshotObject {
                    category: "sofa".into(),
                    crop: None,
                    instance: Some(InstanceId(3)),
                },
                SnapshotObject {
                    category: "bed".into(),
                    crop: None,
                    instance: Some(InstanceId(4)),
                },
            ],
        }],
        frontiers: vec![
            FrontierView {
                image: Some(img(2, &[(9, "wall", 0.8)], None)),
                description: None,
                score: Some(1.5),
            },
            FrontierView {
                image: Some(img(5, &[(10, "floor", 0.4), (11, "toilet", 0.05)], None)),
                description: None,
                score: Some(4.0),
            },
        ],
        note: None,
    }
}

#[test]
fn oracle_answers_parse_and_follow_the_grounding() {
    let s = Surrogate::new(&cfg(NoiseProfileKind::Oracle));
    let set = set();
    // Goal remembered: choose it.
    let r = set
        .request(&goat(Goal::object("bed")), Sampling::default())
        .unwrap();
    let d = parse_decision_goat(&s.answer(&r).text, &[2], 2).unwrap();
    assert_eq!(
        d.choice,
        GoatChoice::Object {
            snapshot: 0,
            object: 1
        }
    );
    // Goal not remembered: the frontier that suggests it (a bathroom for a towel).
    let r = set
        .request(&goat(Goal::object("towel")), Sampling::default())
        .unwrap();
    let d = parse_decision_goat(&s.answer(&r).text, &[2], 2).unwrap();
    assert_eq!(d.choice, GoatChoice::Frontier(1));
    assert!(d.confidence.is_some());

    // Potential: a view of a toilet is relevant for a towel, a wall is not.
    let pot = |f: Arc<Image>| {
        let r = set
            .request(
                &PotentialPrompt {
                    goal: Goal::object("towel"),
                    frontier: f,
                },
                Sampling::default(),
            )
            .unwrap();
        parse_potential(&s.answer(&r).text).unwrap()
    };
    let good = pot(img(
        7,
        &[(1, "toilet", 0.1), (2, "sink", 0.05), (3, "floor", 0.3)],
        None,
    ));
    let bad = pot(img(8, &[(1, "wall", 0.9)], None));
    assert!(good.score > bad.score + 1.0, "{good:?} {bad:?}");
    assert_eq!(bad.goal, Some(Rating::Low));

    // Validate: right object confirmed, wrong rejected.
    let val = |cat: &str, inst: u32| {
        let r = set
            .request(
                &ValidatePrompt {
                    goal: Goal::object("bed"),
                    snapshot: img(1, &[(3, "sofa", 0.2), (4, "bed", 0.1)], None),
                    category: cat.into(),
                    instance: Some(InstanceId(inst)),
                    eqa: None,
                },
                Sampling::default(),
            )
            .unwrap();
        parse_validate(&s.answer(&r).text).unwrap().verdict
    };
    assert_eq!(val("bed", 4), Verdict::Confirm);
    assert_eq!(val("sofa", 3), Verdict::Reject);

    // A-EQA validate: confirmed when the snapshot shows the answer's instance and the
    // answer agrees with the reference; rejected when either fails.
    let val_eqa = |visible: &[(u32, &str, f32)], answer: &str| {
        let r = set
            .request(
                &ValidatePrompt {
                    goal: Goal::object("view"),
                    snapshot: img(1, visible, None),
                    category: "view".into(),
                    instance: None,
                    eqa: Some(crate::prompt::EqaClaim {
                        question: "What colour is the sofa?".into(),
                        answer: answer.into(),
                        reference: Some("blue".into()),
                        answer_instances: vec![InstanceId(3)],
                    }),
                },
                Sampling::default(),
            )
            .unwrap();
        parse_validate(&s.answer(&r).text).unwrap().verdict
    };
    assert_eq!(val_eqa(&[(3, "sofa", 0.2)], "Blue"), Verdict::Confirm);
    assert_eq!(val_eqa(&[(3, "sofa", 0.2)], "red"), Verdict::Reject);
    assert_eq!(val_eqa(&[(4, "bed", 0.2)], "blue"), Verdict::Reject);

    // Prefilter: the goal class first, then its room mates.
    let classes: Vec<String> = ["tv", "toilet", "towel", "bed"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let r = set
        .request(
            &PrefilterPrompt {
                goal: Goal::object("towel"),
                classes: classes.clone(),
                top_k: 2,
            },
            Sampling::default(),
        )
        .unwrap();
    let kept = parse_prefilter(&s.answer(&r).text, &classes, 2).unwrap();
    assert_eq!(kept, vec!["towel".to_string(), "toilet".to_string()]);

    // Judge.
    let mark = |cand: &str| {
        let r = set
            .request(
                &JudgePrompt {
                    question: "q".into(),
                    reference: "the sofa is blue".into(),
                    extra_answers: vec![],
                    candidate: cand.into(),
                },
                Sampling::judge(&scope_core::config::VlmConfig::default()),
            )
            .unwrap();
        parse_judge(&s.answer(&r).text).unwrap()
    };
    assert_eq!(mark("The sofa is blue"), 5);
    assert_eq!(mark("a red chair"), 1);

    // EQA: snapshot with the answer instance.
    let r = set
        .request(
            &DecisionEqaPrompt {
                question: "What colour is the sofa?".into(),
                answer: Some("blue".into()),
                answer_instances: vec![InstanceId(3)],
                forward: None,
                snapshots: goat(Goal::object("bed")).snapshots,
                frontiers: vec![],
                note: None,
            },
            Sampling::default(),
        )
        .unwrap();
    let d = parse_decision_eqa(&s.answer(&r).text, 1, 0).unwrap();
    assert_eq!(
        d.choice,
        EqaChoice::Snapshot {
            snapshot: 0,
            answer: "blue".into()
        }
    );
}

#[test]
fn answers_and_latencies_are_deterministic_per_seed_and_request() {
    let set = set();
    let r = set
        .request(&goat(Goal::object("towel")), Sampling::default())
        .unwrap();
    let a = Surrogate::new(&cfg(NoiseProfileKind::Weak));
    let b = Surrogate::new(&cfg(NoiseProfileKind::Weak));
    assert_eq!(a.answer(&r), b.answer(&r));
    assert_eq!(a.latency(&r), b.latency(&r));
    let mut other = cfg(NoiseProfileKind::Weak);
    other.seed = 99;
    let c = Surrogate::new(&other);
    // Different seeds give different latencies (continuous draws).
    assert_ne!(a.latency(&r), c.latency(&r));
}

#[test]
fn latency_means_follow_the_measured_means_times_the_scale() {
    let s = Surrogate::new(&cfg(NoiseProfileKind::Strong));
    let set = set();
    let mut sum = 0.0;
    let n = 400;
    for i in 0..n {
        let p = JudgePrompt {
            question: format!("q{i}"),
            reference: "r".into(),
            extra_answers: vec![],
            candidate: "c".into(),
        };
        let mut r = set.request(&p, Sampling::default()).unwrap();
        r.kind = CallKind::DecisionGoat;
        sum += s.latency(&r).as_secs_f64();
    }
    let mean = sum / n as f64;
    assert!((mean - 11.5).abs() < 1.0, "mean decision latency {mean}");
    let mut zero = cfg(NoiseProfileKind::Strong);
    zero.time_scale = 0.0;
    let r = set
        .request(&goat(Goal::object("bed")), Sampling::default())
        .unwrap();
    assert_eq!(Surrogate::new(&zero).latency(&r), Duration::ZERO);
}

#[test]
fn noise_profiles_order_accuracy_and_malformed_rates() {
    let set = set();
    let run = |p: NoiseProfileKind| {
        let s = Surrogate::new(&cfg(p));
        let (mut right, mut bad) = (0, 0);
        for i in 0..300u64 {
            let mut g = goat(Goal::object("bed"));
            g.snapshots[0].image = img(1000 + i, &[(3, "sofa", 0.2), (4, "bed", 0.1)], None);
            let r = set.request(&g, Sampling::default()).unwrap();
            match parse_decision_goat(&s.answer(&r).text, &[2], 2) {
                Ok(d)
                    if d.choice
                        == (GoatChoice::Object {
                            snapshot: 0,
                            object: 1,
                        }) =>
                {
                    right += 1
                }
                Ok(_) => {}
                Err(_) => bad += 1,
            }
        }
        (right, bad)
    };
    let (o, ob) = run(NoiseProfileKind::Oracle);
    let (s, _) = run(NoiseProfileKind::Strong);
    let (w, wb) = run(NoiseProfileKind::Weak);
    assert_eq!((o, ob), (300, 0));
    assert!(o > s && s > w, "oracle {o} strong {s} weak {w}");
    assert!(wb > 5, "weak malformed {wb}");
}

#[test]
fn faults_follow_their_rates_and_vary_per_attempt() {
    let mut c = cfg(NoiseProfileKind::Oracle);
    c.faults.rate_429 = 0.25;
    c.faults.rate_500 = 0.25;
    let s = Surrogate::new(&c);
    let set = set();
    let r = set
        .request(&goat(Goal::object("bed")), Sampling::default())
        .unwrap();
    let faults: Vec<Option<Fault>> = (0..400).map(|_| s.next_fault(&r)).collect();
    let none = faults.iter().filter(|f| f.is_none()).count();
    let rl = faults
        .iter()
        .filter(|f| matches!(f, Some(Fault::RateLimited(_))))
        .count();
    assert!((150..250).contains(&none), "{none}");
    assert!((60..140).contains(&rl), "{rl}");
}

#[test]
fn blind_answers_are_deterministic_guesses_that_never_see_the_reference() {
    let set = set();
    let blind = |s: &Surrogate, q: &str| {
        let r = set
            .request(
                &BlindAnswerPrompt { question: q.into() },
                Sampling::default(),
            )
            .unwrap();
        parse_blind_answer(&s.answer(&r).text).unwrap()
    };
    let q = "What colour is the sofa in the living room?";
    // Grounded, the surrogate knows the sofa is turquoise; blind, it cannot.
    let oracle = Surrogate::new(&cfg(NoiseProfileKind::Oracle));
    let grounded = set
        .request(
            &DecisionEqaPrompt {
                question: q.into(),
                answer: Some("Turquoise".into()),
                answer_instances: vec![InstanceId(3)],
                forward: None,
                snapshots: goat(Goal::object("sofa")).snapshots,
                frontiers: vec![],
                note: None,
            },
            Sampling::default(),
        )
        .unwrap();
    assert!(oracle.answer(&grounded).text.contains("Turquoise"));
    for seed in 0..20 {
        for profile in [NoiseProfileKind::Strong, NoiseProfileKind::Weak] {
            let mut c = cfg(profile);
            c.seed = seed;
            let (a, b) = (Surrogate::new(&c), Surrogate::new(&c));
            let r = set
                .request(
                    &BlindAnswerPrompt { question: q.into() },
                    Sampling::default(),
                )
                .unwrap();
            assert_eq!(a.answer(&r), b.answer(&r), "seed {seed}");
            assert!(
                !a.answer(&r).text.to_lowercase().contains("turquoise"),
                "seed {seed}: {}",
                a.answer(&r).text
            );
        }
    }
    // Even a blind request that (wrongly) carries the reference and the answer's view in its
    // grounding is answered from the question alone.
    let mut leaky = set
        .request(
            &BlindAnswerPrompt { question: q.into() },
            Sampling::default(),
        )
        .unwrap();
    let answer_view = img(1, &[(3, "sofa", 0.3)], Some("living_room"));
    leaky.grounding.images = vec![answer_view.grounding()];
    if let Some(g) = leaky.grounding.question.as_mut() {
        g.answer = Some("Turquoise".into());
        g.instances = vec![InstanceId(3)];
    }
    leaky.grounding.references = vec!["Turquoise".into()];
    assert!(!oracle.answer(&leaky).text.contains("Turquoise"));
    // Commonsense still answers what commonsense can.
    assert_eq!(blind(&oracle, "Where is the bed?"), "In the bedroom");
    assert_eq!(
        blind(&oracle, "What is the lamp in the bedroom standing on?"),
        "On the nightstand"
    );
    assert!(
        ["Yes", "No"]
            .contains(&blind(&oracle, "Is the tv in the living room switched on?").as_str())
    );
    assert!(
        ["One", "Two", "Three"]
            .contains(&blind(&oracle, "How many chairs are there in the kitchen?").as_str())
    );
    assert_eq!(
        blind(
            &oracle,
            "What is the red wooden object next to the sofa in the living room?"
        ),
        "I cannot tell without seeing the house"
    );
    // Blind calls have their own latency mean.
    let mut slow = cfg(NoiseProfileKind::Oracle);
    slow.latency_blind_s = 0.0;
    let r = set
        .request(
            &BlindAnswerPrompt { question: q.into() },
            Sampling::default(),
        )
        .unwrap();
    assert_eq!(Surrogate::new(&slow).latency(&r), Duration::ZERO);
    assert!(oracle.latency(&r) > Duration::ZERO);
}

#[test]
fn token_f1_bounds() {
    assert_eq!(token_f1("the sofa is blue", "Sofa blue"), 1.0);
    assert_eq!(token_f1("", "x"), 0.0);
    assert!(token_f1("blue sofa chair", "blue sofa") < 1.0);
}

#[tokio::test(start_paused = true)]
async fn respond_sleeps_the_latency_in_virtual_time() {
    let s = Surrogate::new(&cfg(NoiseProfileKind::Oracle));
    let r = set()
        .request(&goat(Goal::object("bed")), Sampling::default())
        .unwrap();
    let want = s.latency(&r);
    let t0 = tokio::time::Instant::now();
    let ans = s.call(&r).await.unwrap();
    assert!(t0.elapsed() >= want);
    assert_eq!(ans.model, "scope-surrogate");
    assert!(ans.usage.prompt_tokens > 0);
}

/// Issue 14, item 1: for an A-EQA question the prefilter ranks what the question is about
/// (the classes it names, then their room mates), not classes near the placeholder "answer".
#[test]
fn the_eqa_prefilter_ranks_what_the_question_names() {
    let set = PromptSet::embedded().unwrap();
    let s = Surrogate::new(&cfg(NoiseProfileKind::Oracle));
    let classes: Vec<String> = ["oven", "sink", "toilet", "lamp", "towel", "bed", "tv"]
        .iter()
        .map(|c| (*c).to_owned())
        .collect();
    let r = set
        .request(
            &PrefilterPrompt {
                goal: Goal::question("What colour is the lamp next to the bed?"),
                classes: classes.clone(),
                top_k: 2,
            },
            Sampling::default(),
        )
        .unwrap();
    let mut kept = parse_prefilter(&s.answer(&r).text, &classes, 2).unwrap();
    kept.sort();
    assert_eq!(kept, ["bed", "lamp"]);
}

#[test]
fn an_object_is_judged_by_what_its_crop_shows() {
    let s = Surrogate::new(&cfg(NoiseProfileKind::Oracle));
    let set = set();
    let choose = |objects: Vec<SnapshotObject>, goal: Goal| {
        let mut p = goat(goal);
        p.snapshots[0].objects = objects;
        let n = p.snapshots[0].objects.len();
        let r = set.request(&p, Sampling::default()).unwrap();
        parse_decision_goat(&s.answer(&r).text, &[n], 2)
            .unwrap()
            .choice
    };
    let obj = |category: &str, instance: u32, crop: Option<Arc<Image>>| SnapshotObject {
        category: category.into(),
        crop,
        instance: Some(InstanceId(instance)),
    };
    // The detector called the bed (4) a sofa; its crop shows the bed, so the model sees a bed.
    let bed_crop = img(20, &[(4, "bed", 0.5), (9, "wall", 0.3)], None);
    assert_eq!(
        choose(
            vec![obj("sofa", 4, Some(bed_crop.clone()))],
            Goal::object("bed")
        ),
        GoatChoice::Object {
            snapshot: 0,
            object: 0
        }
    );
    // Without the crop the wrong name hides it: the model explores instead.
    assert!(matches!(
        choose(vec![obj("sofa", 4, None)], Goal::object("bed")),
        GoatChoice::Frontier(_)
    ));
    // A crop that does not show its object (a lamp, 7) but the bed misleads: the model takes
    // the lamp for the bed.
    let wrong = img(21, &[(4, "bed", 0.6), (7, "lamp", 0.01)], None);
    assert_eq!(
        choose(
            vec![obj("lamp", 7, Some(wrong)), obj("sofa", 3, None)],
            Goal::object("bed")
        ),
        GoatChoice::Object {
            snapshot: 0,
            object: 0
        }
    );
}
