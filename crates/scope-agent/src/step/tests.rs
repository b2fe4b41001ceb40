//! Unit tests of the step state machine.

use super::*;
use crate::fixtures::{img, step_input};
use scope_core::InstanceId;
use scope_core::config::{ExplorationKind, PrefilterFallback};
use scope_vlm::VlmRequest;
use scope_vlm::parse::Verdict;
use scope_vlm::prompt::Goal;

fn input(n_frontiers: u32, images: bool) -> StepInput {
    step_input(n_frontiers, images)
}

/// Runs a step, answering each call from `script(kind, n-th call of that kind)`.
fn run(
    cfg: &MethodConfig,
    agent: &mut Agent,
    inp: StepInput,
    mut script: impl FnMut(CallKind, usize, &VlmRequest) -> Result<String, String>,
) -> (StepReport, Vec<(CallKind, VlmRequest)>) {
    let _ = cfg;
    agent.start_step(inp).unwrap();
    let mut log: Vec<(CallKind, VlmRequest)> = Vec::new();
    let mut t = 0.0;
    loop {
        if let Some(r) = agent.poll_outcome() {
            return (r, log);
        }
        let need = agent
            .poll_need()
            .expect("a step without outcome needs something");
        match need {
            Need::Render { id, frontier } => {
                agent
                    .handle_render(id, Some(img(500 + u64::from(frontier.0))), Vec::new())
                    .unwrap();
            }
            Need::Vlm { id, request } => {
                let kind = request.kind;
                let n = log.iter().filter(|(k, _)| *k == kind).count();
                let ans = script(kind, n, &request);
                log.push((kind, *request));
                t += 1.0;
                agent.handle_vlm(t, id, ans).unwrap();
            }
        }
    }
}

fn agent(cfg: &MethodConfig) -> Agent {
    Agent::new(
        cfg,
        Arc::new(PromptSet::embedded().unwrap()),
        Sampling::default(),
        Task::Goat(Goal::object("bed")),
    )
}

fn text_of(r: &VlmRequest) -> String {
    r.parts
        .iter()
        .filter_map(|p| match p {
            scope_vlm::Part::Text(t) => Some(t.as_str()),
            _ => None,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

const POT: &str = "Semantic richness: High\nExplorability: Medium\nGoal relevance: High\nScore: 4.5\nReason: bedroom.";

#[test]
fn reject_three_times_then_accept() {
    let cfg = MethodConfig::default();
    let mut a = agent(&cfg);
    let (rep, log) = run(&cfg, &mut a, input(2, true), |k, _, _| {
        Ok(match k {
            CallKind::Potential => POT.into(),
            CallKind::DecisionGoat => "Snapshot 0, Object 0\nConfidence: 80\nReason: a bed.".into(),
            CallKind::Validate => "REJECT\nReason: not a bed.".into(),
            _ => String::new(),
        })
    });
    assert_eq!(
        rep.outcome,
        StepOutcome::Object {
            instance: InstanceId(7),
            snapshot: 0,
            confidence: Some(80.0),
            forced: false
        }
    );
    let kinds: Vec<CallKind> = log.iter().map(|(k, _)| *k).collect();
    assert_eq!(
        kinds.iter().filter(|k| **k == CallKind::Validate).count(),
        3
    );
    assert_eq!(
        kinds
            .iter()
            .filter(|k| **k == CallKind::DecisionGoat)
            .count(),
        4
    );
    // Notes escalate in the re-consulted decisions.
    let decisions: Vec<String> = log
        .iter()
        .filter(|(k, _)| *k == CallKind::DecisionGoat)
        .map(|(_, r)| text_of(r))
        .collect();
    assert!(decisions[1].contains("Reconsider"));
    assert!(decisions[2].contains("not suitable"));
    assert!(decisions[3].contains("best choice"));
    assert_eq!(rep.decisions.len(), 4);
    assert_eq!(rep.decisions[0].verdict, Some(Verdict::Reject));
    assert_eq!(rep.decisions[3].verdict, None);
    // Frontier scores were shown (E from the graph).
    assert!(decisions[0].contains("(score "), "{}", decisions[0]);
}

#[test]
fn attempts_exhausted_ends_the_subtask_and_malformed_is_reasked_with_the_note() {
    let cfg = MethodConfig::default();
    let mut a = agent(&cfg);
    let (rep, log) = run(&cfg, &mut a, input(1, true), |k, _, _| {
        Ok(match k {
            CallKind::Potential => POT.into(),
            _ => "I would go to Frontier 9.".into(),
        })
    });
    assert_eq!(rep.outcome, StepOutcome::End(EndReason::AttemptsExhausted));
    let dec: Vec<&VlmRequest> = log
        .iter()
        .filter(|(k, _)| *k == CallKind::DecisionGoat)
        .map(|(_, r)| r)
        .collect();
    assert_eq!(dec.len(), 5);
    assert!(
        text_of(dec[1]).contains("There is no Frontier 9"),
        "{}",
        text_of(dec[1])
    );
    assert!(
        rep.decisions
            .iter()
            .all(|d| matches!(d.choice, RecordedChoice::Malformed(_)))
    );
}

#[test]
fn rejected_at_the_limit_is_forced_and_confidence_recorded() {
    let cfg = MethodConfig {
        policy: scope_core::config::PolicyConfig {
            max_attempts: 2,
            ..Default::default()
        },
        ..MethodConfig::default()
    };
    let mut a = agent(&cfg);
    let (rep, _) = run(&cfg, &mut a, input(1, true), |k, n, _| {
        Ok(match k {
            CallKind::Potential => POT.into(),
            CallKind::DecisionGoat if n == 0 => {
                "Snapshot 0, Object 1\nConfidence: 40\nReason: lamp".into()
            }
            CallKind::DecisionGoat => "**Snapshot 0, Object 0**\nConfidence: 65".into(),
            CallKind::Validate => "REJECT".into(),
            _ => String::new(),
        })
    });
    assert_eq!(
        rep.outcome,
        StepOutcome::Object {
            instance: InstanceId(7),
            snapshot: 0,
            confidence: Some(65.0),
            forced: true
        }
    );
    assert_eq!(rep.decisions[0].confidence, Some(40.0));
}

#[test]
fn at_the_limit_after_a_rejection_the_switch_executes_or_stops() {
    for (on_exhausted, want) in [
        (
            scope_core::config::OnExhausted::Execute,
            StepOutcome::Object {
                instance: InstanceId(7),
                snapshot: 0,
                confidence: Some(65.0),
                forced: true,
            },
        ),
        (
            scope_core::config::OnExhausted::Stop,
            StepOutcome::End(EndReason::RejectedAtLimit),
        ),
    ] {
        let mut cfg = MethodConfig::default();
        cfg.policy.max_attempts = 3;
        cfg.validator.on_exhausted = on_exhausted;
        let mut a = agent(&cfg);
        let (rep, log) = run(&cfg, &mut a, input(1, true), |k, n, _| {
            Ok(match k {
                CallKind::Potential => POT.into(),
                CallKind::DecisionGoat if n == 1 => {
                    "Snapshot 0, Object 1\nConfidence: 40\nReason: lamp".into()
                }
                CallKind::DecisionGoat => "Snapshot 0, Object 0\nConfidence: 65".into(),
                CallKind::Validate => "REJECT\nReason: no.".into(),
                _ => String::new(),
            })
        });
        assert_eq!(rep.outcome, want, "{on_exhausted:?}");
        assert_eq!(rep.decisions.len(), 3);
        assert!(
            rep.decisions
                .iter()
                .all(|d| d.verdict == Some(Verdict::Reject))
        );
        // The notes accumulate, one per rejected choice, escalating per choice: the lamp's first
        // rejection gets the first note although it is the step's second rejection.
        let prompts: Vec<String> = log
            .iter()
            .filter(|(k, _)| *k == CallKind::DecisionGoat)
            .map(|(_, r)| text_of(r))
            .collect();
        assert_eq!(prompts.len(), 3);
        assert!(!prompts[0].contains("rejected"));
        assert!(
            prompts[1].contains("Your previous choice (bed)"),
            "{}",
            prompts[1]
        );
        let third = &prompts[2];
        assert!(third.contains("Your previous choice (bed)"), "{third}");
        assert!(third.contains("Your previous choice (lamp)"), "{third}");
        assert!(!third.contains("not suitable"), "{third}");
    }
}

#[test]
fn rejection_counts_are_per_step() {
    // Rejected three times in one step, the bed is validated again in the next step.
    let mut cfg = MethodConfig::default();
    cfg.policy.max_attempts = 3;
    let mut a = agent(&cfg);
    let script = |k: CallKind, _: usize, _: &VlmRequest| -> Result<String, String> {
        Ok(match k {
            CallKind::Potential => POT.into(),
            CallKind::DecisionGoat => "Snapshot 0, Object 0\nConfidence: 65".into(),
            CallKind::Validate => "REJECT\nReason: no.".into(),
            _ => String::new(),
        })
    };
    let (_, log) = run(&cfg, &mut a, input(1, true), script);
    assert_eq!(
        log.iter().filter(|(k, _)| *k == CallKind::Validate).count(),
        3
    );
    let (_, log) = run(&cfg, &mut a, input(1, true), script);
    assert_eq!(
        log.iter().filter(|(k, _)| *k == CallKind::Validate).count(),
        3
    );
}

/// Drains every need of a step, answering potentials with scores that differ per frontier
/// in the given order (forward or reversed), and returns the decision request's text.
fn decision_text_after_answering(reverse: bool) -> (String, f32) {
    let cfg = MethodConfig::default();
    let mut a = agent(&cfg);
    // Frontiers 1.5 m apart: their 3 m update discs overlap, so order would matter.
    let mut inp = input(4, true);
    for (i, f) in inp.frontiers.iter_mut().enumerate() {
        f.position_xz = [i as f32 * 1.5, -2.0];
    }
    a.start_step(inp).unwrap();
    let mut needs = Vec::new();
    while let Some(n) = a.poll_need() {
        needs.push(n);
    }
    let mut pots: Vec<(CallId, usize)> = needs
        .iter()
        .enumerate()
        .filter_map(|(i, n)| match n {
            Need::Vlm { id, request } if request.kind == CallKind::Potential => Some((*id, i)),
            _ => None,
        })
        .collect();
    assert_eq!(pots.len(), 4);
    if reverse {
        pots.reverse();
    }
    for (id, i) in pots {
        let score = 1.5 + i as f32;
        let ans = format!(
            "Semantic richness: High\nExplorability: Low\nGoal relevance: Medium\nScore: {score}\nReason: x."
        );
        a.handle_vlm(1.0, id, Ok(ans)).unwrap();
    }
    // The prefilter (it runs whenever classes were seen) keeps both.
    for n in &needs {
        if let Need::Vlm { id, request } = n
            && request.kind == CallKind::Prefilter
        {
            a.handle_vlm(1.0, *id, Ok("bed, lamp".into())).unwrap();
        }
    }
    let decision = a
        .poll_need()
        .expect("the decision call once every estimate is in");
    let Need::Vlm { request, .. } = decision else {
        panic!("expected the decision call");
    };
    (text_of(&request), a.graph().potential(2.0, -2.0))
}

#[test]
fn graph_and_decision_do_not_depend_on_the_order_estimates_arrive_in() {
    let (fwd, p_fwd) = decision_text_after_answering(false);
    let (rev, p_rev) = decision_text_after_answering(true);
    assert_eq!(fwd, rev);
    assert_eq!(p_fwd.to_bits(), p_rev.to_bits());
}

#[test]
fn frontier_choice_passes_and_estimates_feed_graph_and_cache() {
    let cfg = MethodConfig::default();
    let mut a = agent(&cfg);
    let (rep, log) = run(&cfg, &mut a, input(3, false), |k, _, _| {
        Ok(match k {
            CallKind::Potential => POT.into(),
            _ => "Frontier 2\nConfidence: 55\nReason: unexplored".into(),
        })
    });
    assert_eq!(
        rep.outcome,
        StepOutcome::Frontier {
            id: FrontierId(2),
            confidence: Some(55.0)
        }
    );
    assert_eq!(
        log.iter()
            .filter(|(k, _)| *k == CallKind::Potential)
            .count(),
        3
    );
    assert_eq!(a.cache().len(), 3);
    assert!(a.graph().potential(2.0, -2.0) > 3.0);
    // The next step does not re-estimate cached frontiers.
    let (_, log2) = run(&cfg, &mut a, input(3, true), |_, _, _| {
        Ok("Frontier 0".into())
    });
    assert_eq!(
        log2.iter()
            .filter(|(k, _)| *k == CallKind::Potential)
            .count(),
        0
    );
}

#[test]
fn variants_change_what_runs() {
    // 3D-Mem: no potentials, no scores, no validator.
    let cfg = MethodConfig {
        potential: scope_core::config::PotentialConfig {
            enabled: false,
            ..Default::default()
        },
        graph: scope_core::config::GraphConfig {
            enabled: false,
            ..Default::default()
        },
        validator: scope_core::config::ValidatorConfig {
            enabled: false,
            ..Default::default()
        },
        ..MethodConfig::default()
    };
    let mut a = agent(&cfg);
    let (rep, log) = run(&cfg, &mut a, input(2, true), |_, _, _| {
        Ok("Snapshot 0, Object 0".into())
    });
    assert!(matches!(
        rep.outcome,
        StepOutcome::Object { forced: false, .. }
    ));
    let kinds: Vec<CallKind> = log.iter().map(|(k, _)| *k).collect();
    assert_eq!(kinds, [CallKind::Prefilter, CallKind::DecisionGoat]);
    assert!(!text_of(&log[1].1).contains("(score "));
    // Text-only frontiers.
    let cfg = MethodConfig {
        policy: scope_core::config::PolicyConfig {
            frontier_images: false,
            ..Default::default()
        },
        ..MethodConfig::default()
    };
    let mut a = agent(&cfg);
    let (_, log) = run(&cfg, &mut a, input(1, true), |k, _, _| {
        Ok(if k == CallKind::Potential {
            POT.into()
        } else {
            "Frontier 0".into()
        })
    });
    let dec = &log
        .iter()
        .find(|(k, _)| *k == CallKind::DecisionGoat)
        .unwrap()
        .1;
    assert!(text_of(dec).contains("unexplored area"));
    // Nearest frontier: no VLM without snapshots.
    let cfg = MethodConfig {
        exploration: ExplorationKind::NearestFrontier,
        ..MethodConfig::default()
    };
    let mut a = agent(&cfg);
    let mut inp = input(3, true);
    inp.snapshots.clear();
    let (rep, log) = run(&cfg, &mut a, inp, |_, _, _| Err("no call expected".into()));
    assert_eq!(
        rep.outcome,
        StepOutcome::Frontier {
            id: FrontierId(0),
            confidence: None
        }
    );
    assert!(log.is_empty());
}

#[test]
fn eqa_answer_is_validated_against_the_snapshot() {
    let cfg = MethodConfig::default();
    let mut a = Agent::new(
        &cfg,
        Arc::new(PromptSet::embedded().unwrap()),
        Sampling::default(),
        Task::Eqa(EqaTask {
            question: "What colour is the bed?".into(),
            grounding_answer: None,
            grounding_instances: vec![],
        }),
    );
    let (rep, log) = run(&cfg, &mut a, input(1, true), |k, _, _| {
        Ok(match k {
            CallKind::Potential => POT.into(),
            CallKind::DecisionEqa => "Snapshot 0\nAnswer: white\nConfidence: 70".into(),
            CallKind::Validate => "CONFIRM\nReason: the bed is white".into(),
            _ => String::new(),
        })
    });
    assert_eq!(
        rep.outcome,
        StepOutcome::Answer {
            snapshot: 0,
            answer: "white".into(),
            confidence: Some(70.0),
            forced: false
        }
    );
    let v = &log
        .iter()
        .find(|(k, _)| *k == CallKind::Validate)
        .unwrap()
        .1;
    let text = text_of(v);
    assert!(text.contains("\"white\""), "{text}");
    assert!(text.contains("What colour is the bed?"), "{text}");
    assert!(text.contains("supports the answer"), "{text}");
    let p = &log
        .iter()
        .find(|(k, _)| *k == CallKind::Potential)
        .unwrap()
        .1;
    let text = text_of(p);
    assert!(
        text.contains("to answer this question: \"What colour is the bed?\""),
        "{text}"
    );
}

/// Issue 14, item 2: the reference filters classes every step, however few there are, and a
/// failed prefilter call shows all classes (ours) or the first `prefilter_top_k`
/// alphabetically (the reference code, `prefilter_on_failure = "first-k"`).
#[test]
fn the_prefilter_runs_with_few_classes_and_its_failure_follows_the_switch() {
    let decision_after_failed_prefilter = |fallback: PrefilterFallback| {
        let mut cfg = MethodConfig::default();
        cfg.policy.prefilter_top_k = 1;
        cfg.policy.prefilter_on_failure = fallback;
        let mut a = agent(&cfg);
        let (_, log) = run(&cfg, &mut a, input(1, true), |k, _, _| match k {
            CallKind::Potential => Ok(POT.into()),
            CallKind::Prefilter => Err("HTTP 500".into()),
            CallKind::DecisionGoat => Ok("Frontier 0\nConfidence: 50\nReason: explore.".into()),
            _ => Ok(String::new()),
        });
        let prefilters = log
            .iter()
            .filter(|(k, _)| *k == CallKind::Prefilter)
            .count();
        assert_eq!(
            prefilters, 1,
            "two classes (bed, lamp) are enough to filter"
        );
        let decision = log
            .iter()
            .find(|(k, _)| *k == CallKind::DecisionGoat)
            .map(|(_, r)| text_of(r))
            .unwrap();
        (decision.contains("bed"), decision.contains("lamp"))
    };
    assert_eq!(
        decision_after_failed_prefilter(PrefilterFallback::All),
        (true, true)
    );
    assert_eq!(
        decision_after_failed_prefilter(PrefilterFallback::FirstK),
        (true, false),
        "the reference keeps the first class alphabetically"
    );
    // With the default top-k of 10, two classes are still filtered.
    let cfg = MethodConfig::default();
    let mut a = agent(&cfg);
    let (_, log) = run(&cfg, &mut a, input(1, true), |k, _, _| match k {
        CallKind::Potential => Ok(POT.into()),
        CallKind::DecisionGoat => Ok("Frontier 0\nConfidence: 50\nReason: explore.".into()),
        _ => Ok("bed".into()),
    });
    assert!(log.iter().any(|(k, _)| *k == CallKind::Prefilter));
}

/// Issue 14, item 1: the A-EQA prefilter is asked about the question, not about an object of
/// the category "answer".
#[test]
fn the_eqa_prefilter_sees_the_question() {
    let cfg = MethodConfig::default();
    let mut a = Agent::new(
        &cfg,
        Arc::new(PromptSet::embedded().unwrap()),
        Sampling::default(),
        Task::Eqa(EqaTask {
            question: "What colour is the lamp next to the bed?".into(),
            grounding_answer: None,
            grounding_instances: vec![],
        }),
    );
    let (_, log) = run(&cfg, &mut a, input(1, true), |k, _, _| {
        Ok(match k {
            CallKind::Potential => POT.into(),
            CallKind::Prefilter => "lamp\nbed".into(),
            CallKind::DecisionEqa => "Frontier 0\nConfidence: 40\nReason: look further.".into(),
            _ => String::new(),
        })
    });
    let prefilter = log
        .iter()
        .find(|(k, _)| *k == CallKind::Prefilter)
        .map(|(_, r)| text_of(r))
        .expect("a prefilter call");
    assert!(
        prefilter.contains("What colour is the lamp next to the bed?"),
        "{prefilter}"
    );
    assert!(!prefilter.contains("\"answer\""), "{prefilter}");
    assert!(prefilter.contains("answering the question"), "{prefilter}");
}

#[test]
fn with_the_reference_cache_one_graph_lives_for_the_episode_and_hits_feed_it() {
    let answer = |k: CallKind, _: usize, _: &VlmRequest| -> Result<String, String> {
        Ok(match k {
            CallKind::Potential => POT.into(),
            CallKind::DecisionGoat => "Frontier 0\nConfidence: 50\nReason: explore.".into(),
            _ => String::new(),
        })
    };
    // The frontier's node after its estimate (P 4.5, α ≈ 0.76 from the prior 0 at 0.71 m).
    let at = |a: &Agent| a.graph().potential(2.0, -2.0);
    for reference in [false, true] {
        let mut cfg = MethodConfig::default();
        cfg.potential.reference_cache = reference;
        let mut a = agent(&cfg);
        let (_, log) = run(&cfg, &mut a, input(1, true), answer);
        assert_eq!(
            log.iter()
                .filter(|(k, _)| *k == CallKind::Potential)
                .count(),
            1
        );
        let first = at(&a);
        assert!(first > 3.0, "{first}");
        // Same step inputs again: a cache hit within the subtask is not applied twice.
        run(&cfg, &mut a, input(1, true), answer);
        assert_eq!(at(&a), first);
        let events = a.graph().events();
        a.new_subtask(Task::Goat(Goal::object("sofa")));
        if reference {
            // The episode's graph carries over, values, visits and events included.
            assert_eq!(at(&a), first);
            assert_eq!(a.graph().events(), events);
        } else {
            // A fresh graph for the new goal, which rescores the frontier.
            assert_eq!(a.graph().events(), 0);
        }
        let (_, log) = run(&cfg, &mut a, input(1, true), answer);
        let rescored = log
            .iter()
            .filter(|(k, _)| *k == CallKind::Potential)
            .count();
        assert_eq!(
            rescored,
            usize::from(!reference),
            "reference_cache = {reference}"
        );
        // Either way the frontier's node holds its estimate, never the prior.
        assert!(at(&a) > 3.0, "reference_cache = {reference}: {}", at(&a));
        let decision = log
            .iter()
            .find(|(k, _)| *k == CallKind::DecisionGoat)
            .map(|(_, r)| text_of(r))
            .unwrap();
        assert!(!decision.contains("score 1.00"), "{decision}");
    }
}

#[test]
fn a_cache_hit_in_a_fresh_graph_feeds_it() {
    // With the reference cache, a hit in a graph that never saw the frontier (a new agent
    // sharing the cache) still applies the estimate instead of leaving the prior.
    let mut cfg = MethodConfig::default();
    cfg.potential.reference_cache = true;
    let mut a = agent(&cfg);
    run(&cfg, &mut a, input(1, true), |k, _, _| {
        Ok(match k {
            CallKind::Potential => POT.into(),
            _ => "Frontier 0\nConfidence: 50\nReason: explore.".into(),
        })
    });
    let cache = a.cache().clone();
    let mut b = agent(&cfg);
    b.estimator.replace_cache(cache);
    let (_, log) = run(&cfg, &mut b, input(1, true), |k, _, _| {
        Ok(match k {
            CallKind::Potential => POT.into(),
            _ => "Frontier 0\nConfidence: 50\nReason: explore.".into(),
        })
    });
    assert!(log.iter().all(|(k, _)| *k != CallKind::Potential));
    assert!(b.graph().potential(2.0, -2.0) > 3.0);
}
