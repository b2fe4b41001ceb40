//! Unit tests and property tests of the metrics.

use super::*;
use proptest::prelude::*;
use scope_runtime::record::{DecisionRow, SubtaskEnd};
use scope_runtime::spec::Benchmark;

/// A GOAT subtask record for tests.
pub(crate) fn rec(
    goal_type: GoalKindTag,
    success: Option<bool>,
    spl: Option<f64>,
    chosen: Option<u32>,
) -> SubtaskRecord {
    SubtaskRecord {
        episode_index: 0,
        episode_id: "ep-0".into(),
        scene: "house-0".into(),
        subtask: 0,
        goal_type,
        goal: "chair".into(),
        success,
        spl,
        d_gt_m: Some(4.0),
        final_distance_m: Some(0.5),
        path_m: 5.0,
        steps: 7,
        budget: 50,
        end: SubtaskEnd::Reached,
        chosen_instance: chosen,
        chosen_correct: chosen.map(|_| success == Some(true)),
        final_confidence: Some(80.0),
        forced: false,
        answer: None,
        reference_answer: None,
        trajectory: vec![[0.0, 0.0, 0.0], [1.0, 0.0, -1.0]],
        decisions: vec![DecisionRow {
            step: 0,
            attempt: 1,
            choice: "frontier 1".into(),
            confidence: Some(60.0),
            verdict: None,
            reason: "looks promising".into(),
            potentials: Vec::new(),
        }],
        vlm: VlmUsage::default(),
        agent_map_png: None,
    }
}

fn close(a: f64, b: f64) {
    assert!((a - b).abs() < 1e-9, "{a} vs {b}");
}

#[test]
fn sr_spl_overall_and_per_goal_with_unreachable_excluded() {
    use GoalKindTag::*;
    let rows = vec![
        rec(Object, Some(true), Some(0.5), Some(3)),
        rec(Object, Some(false), Some(0.0), None),
        rec(Object, None, None, None),
        rec(Image, Some(true), Some(1.0), None),
        rec(Description, None, None, None),
        rec(Question, None, None, None),
    ];
    let m = goat_metrics(&rows);
    assert_eq!(m.overall.subtasks, 5);
    assert_eq!(m.overall.scored, 3);
    assert_eq!(m.overall.unreachable, 2);
    assert_eq!(m.overall.successes, 2);
    close(m.overall.sr, 200.0 / 3.0);
    close(m.overall.spl, 50.0);
    let o = &m.by_goal[&Object];
    assert_eq!((o.scored, o.unreachable, o.successes), (2, 1, 1));
    close(o.sr, 50.0);
    close(o.spl, 25.0);
    close(m.by_goal[&Image].spl, 100.0);
    // Only unreachable goals: 0, not NaN.
    let d = &m.by_goal[&Description];
    assert_eq!((d.scored, d.unreachable, d.sr, d.spl), (0, 1, 0.0, 0.0));
    assert!(!m.by_goal.contains_key(&Question));
    assert_eq!(m.success_by_snapshot.successes, 2);
    assert_eq!(m.success_by_snapshot.by_snapshot, 1);
    close(m.success_by_snapshot.percent, 50.0);
    let empty = goat_metrics(&[]);
    assert_eq!(empty.overall.sr, 0.0);
    assert_eq!(empty.success_by_snapshot.percent, 0.0);
}

#[test]
fn a_failure_never_counts_spl() {
    // A failed subtask with a (bogus) positive SPL still contributes 0.
    let m = goat_metrics(&[rec(GoalKindTag::Object, Some(false), Some(0.9), None)]);
    assert_eq!(m.overall.spl, 0.0);
}

#[test]
fn llm_match_mapping() {
    let got: Vec<f64> = (1..=5).map(|s| llm_match_score(s).unwrap()).collect();
    assert_eq!(got, vec![0.0, 25.0, 50.0, 75.0, 100.0]);
    assert_eq!(llm_match_score(0), Err(MetricsError::BadMark(0)));
    assert_eq!(llm_match_score(6), Err(MetricsError::BadMark(6)));
}

#[test]
fn llm_match_and_spl_with_fallbacks() {
    let q = |mark, blind_mark, d_gt_m, path_m| JudgedQuestion {
        mark,
        blind_mark,
        d_gt_m,
        path_m,
    };
    let qs = vec![
        q(Some(5), None, Some(2.0), 4.0),    // 100, spl 50
        q(Some(3), Some(5), Some(3.0), 1.0), // 50 (own mark wins), spl 50
        q(None, Some(2), Some(1.0), 2.0),    // blind 25, spl 12.5
        q(None, None, None, 3.0),            // 0, no d_gt
        q(Some(4), None, None, 9.0),         // 75, no d_gt → spl 75
    ];
    let m = llm_match(&qs).unwrap();
    assert_eq!(m.questions, 5);
    assert_eq!(m.answered, 3);
    assert_eq!(m.blind_fallbacks, 1);
    assert_eq!(m.unscored, 1);
    assert_eq!(m.without_d_gt, 2);
    close(m.llm_match, (100.0 + 50.0 + 25.0 + 0.0 + 75.0) / 5.0);
    close(m.llm_spl, (50.0 + 50.0 + 12.5 + 0.0 + 75.0) / 5.0);
    assert!(llm_match(&[q(Some(9), None, None, 0.0)]).is_err());
    assert!(llm_match(&[q(None, Some(0), None, 0.0)]).is_err());
    assert_eq!(llm_match(&[]).unwrap().llm_match, 0.0);
    // 0/0 efficiency: started on the answer and never moved.
    close(
        llm_match(&[q(Some(5), None, Some(0.0), 0.0)])
            .unwrap()
            .llm_spl,
        100.0,
    );
}

#[test]
fn judged_question_from_record_drops_mark_without_answer() {
    let mut r = rec(GoalKindTag::Question, None, None, None);
    let q = JudgedQuestion::from_record(&r, Some(4), Some(2));
    assert_eq!(q.mark, None);
    assert_eq!(q.blind_mark, Some(2));
    assert_eq!(q.d_gt_m, Some(4.0));
    r.answer = Some("blue".into());
    assert_eq!(JudgedQuestion::from_record(&r, Some(4), None).mark, Some(4));
}

#[test]
fn ece_hand_computed() {
    // Bin [90,100]: confidences 95, 100 with 1 of 2 correct → conf 97.5, acc 50.
    // Bin [20,30): confidence 25, correct → conf 25, acc 100.
    // ECE = 2/3·47.5 + 1/3·75 = 56.666...
    let cal = ece(&[95.0, 100.0, 25.0], &[true, false, true], 10).unwrap();
    assert_eq!(cal.n, 3);
    close(cal.ece, 2.0 / 3.0 * 47.5 + 75.0 / 3.0);
    assert_eq!(cal.bins.len(), 10);
    let top = &cal.bins[9];
    assert_eq!(top.count, 2);
    close(top.mean_confidence_pct.unwrap(), 97.5);
    close(top.accuracy_pct.unwrap(), 50.0);
    assert_eq!(cal.bins[2].count, 1);
    assert_eq!(cal.bins[0].mean_confidence_pct, None);
    close(cal.bins[2].lo_pct, 20.0);
    close(cal.bins[2].hi_pct, 30.0);
    // Perfectly calibrated: 10 choices at 70 % with 7 correct.
    let c: Vec<f64> = vec![70.0; 10];
    let ok: Vec<bool> = (0..10).map(|i| i < 7).collect();
    close(ece(&c, &ok, 10).unwrap().ece, 0.0);
    assert_eq!(ece(&[], &[], 10).unwrap().ece, 0.0);
}

#[test]
fn graded_ece_and_the_eqa_answers() {
    // Two answers at 80 % (bin 8): marks 5 and 3 → correctness 1 and 0.5, acc 75 %;
    // one at 20 % (bin 2) with mark 1 → 0. ECE = 2/3·|75 − 80| + 1/3·|0 − 20| = 10.
    let cal = ece_graded(&[80.0, 80.0, 20.0], &[1.0, 0.5, 0.0], 10).unwrap();
    close(cal.ece, 10.0);
    // 0/1 correctness is the plain ECE.
    let c = [95.0, 100.0, 25.0];
    close(
        ece_graded(&c, &[1.0, 0.0, 1.0], 10).unwrap().ece,
        ece(&c, &[true, false, true], 10).unwrap().ece,
    );
    assert!(matches!(
        ece_graded(&[50.0], &[1.5], 10),
        Err(MetricsError::BadCorrectness { index: 0, .. })
    ));
    let q = |answer: Option<&str>, conf: Option<f32>| {
        let mut r = rec(GoalKindTag::Question, None, None, None);
        r.answer = answer.map(str::to_owned);
        r.final_confidence = conf;
        r
    };
    let qs = vec![
        q(Some("blue"), Some(80.0)),
        q(Some("red"), Some(80.0)),
        q(Some("a sofa"), Some(20.0)),
        q(None, None),
        q(Some("unmarked"), Some(90.0)),
    ];
    let marks = [Some(5), Some(3), Some(1), Some(4), None];
    let cal = eqa_calibration(&qs, &marks, 10).unwrap();
    assert_eq!((cal.n, cal.skipped), (3, 2));
    close(cal.ece, 10.0);
    assert!(matches!(
        eqa_calibration(&qs[..1], &[Some(9)], 10),
        Err(MetricsError::BadMark(9))
    ));
}

#[test]
fn ece_rejects_bad_input() {
    assert_eq!(ece(&[50.0], &[true], 0), Err(MetricsError::NoBins));
    assert!(matches!(
        ece(&[50.0], &[], 10),
        Err(MetricsError::LengthMismatch { .. })
    ));
    assert!(matches!(
        ece(&[10.0, 100.5], &[true, true], 10),
        Err(MetricsError::BadConfidence { index: 1, .. })
    ));
    assert!(ece(&[f64::NAN], &[true], 10).is_err());
}

#[test]
fn goat_calibration_skips_missing() {
    use GoalKindTag::*;
    let mut no_conf = rec(Object, Some(true), Some(1.0), Some(1));
    no_conf.final_confidence = None;
    let rows = vec![
        rec(Object, Some(true), Some(1.0), Some(1)), // 80 %, correct
        rec(Image, Some(false), Some(0.0), Some(2)), // 80 %, wrong
        rec(Object, Some(false), Some(0.0), None),   // no choice → skipped
        no_conf,                                     // skipped
    ];
    let cal = goat_calibration(&rows, 10).unwrap();
    assert_eq!((cal.n, cal.skipped), (2, 2));
    close(cal.ece, 30.0);
}

#[test]
fn vlm_accounting_per_episode() {
    let mut a = rec(GoalKindTag::Object, Some(true), Some(1.0), None);
    a.vlm.calls.insert("potential".into(), 3);
    a.vlm.calls.insert("decision-goat".into(), 2);
    a.vlm.failed.insert("potential".into(), 1);
    a.vlm.prompt_tokens = 1000;
    a.vlm.completion_tokens = 100;
    a.vlm.cost_usd = 0.25;
    let mut b = a.clone();
    b.subtask = 1;
    let ep = EpisodeRecord {
        index: 4,
        id: "ep-4".into(),
        scene: "house-1".into(),
        benchmark: Benchmark::Goat,
        status: scope_runtime::record::EpisodeStatus::Finished,
        subtasks: vec![a, b],
        steps: 14,
        wall_s: 2.0,
        map_bytes: 1 << 20,
        exchanges: Vec::new(),
        views: Vec::new(),
        images: Vec::new(),
    };
    let empty = EpisodeRecord {
        index: 5,
        subtasks: vec![],
        ..ep.clone()
    };
    let per = vlm_per_episode(&[ep, empty]);
    assert_eq!(per[0].index, 4);
    assert_eq!(per[0].calls, 10);
    assert_eq!(per[0].failed, 2);
    assert_eq!(per[0].tokens, 2200);
    close(per[0].cost_usd, 0.5);
    assert_eq!(per[1].calls, 0);
    let s = vlm_summary(&per);
    assert_eq!(s.episodes, 2);
    close(s.mean_calls, 5.0);
    close(s.mean_tokens, 1100.0);
    close(s.mean_cost_usd, 0.25);
    assert_eq!(vlm_summary(&[]).mean_calls, 0.0);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn ece_bounds_and_single_bin(
        rows in proptest::collection::vec((0.0f64..=100.0, any::<bool>()), 0..40),
        bins in 1usize..20,
    ) {
        let (c, ok): (Vec<f64>, Vec<bool>) = rows.iter().copied().unzip();
        let cal = ece(&c, &ok, bins).unwrap();
        prop_assert!((0.0..=100.0 + 1e-9).contains(&cal.ece));
        prop_assert_eq!(cal.bins.len(), bins);
        prop_assert_eq!(cal.bins.iter().map(|b| b.count).sum::<u32>() as usize, c.len());
        // One bin: ECE is |accuracy − mean confidence| of everything.
        let one = ece(&c, &ok, 1).unwrap();
        if !c.is_empty() {
            let n = c.len() as f64;
            let acc = 100.0 * ok.iter().filter(|&&x| x).count() as f64 / n;
            let conf = c.iter().sum::<f64>() / n;
            prop_assert!((one.ece - (acc - conf).abs()).abs() < 1e-9);
        }
        // Any binning's ECE is at least the one-bin value (triangle inequality).
        prop_assert!(cal.ece + 1e-9 >= one.ece);
    }

    #[test]
    fn rates_are_bounded(
        rows in proptest::collection::vec(
            (proptest::option::of(any::<bool>()), 0.0f64..=1.0, 0u8..3), 0..30),
    ) {
        let recs: Vec<SubtaskRecord> = rows
            .iter()
            .map(|&(s, spl, g)| {
                let g = [GoalKindTag::Object, GoalKindTag::Description, GoalKindTag::Image]
                    [usize::from(g)];
                rec(g, s, s.map(|ok| if ok { spl } else { 0.0 }), None)
            })
            .collect();
        let m = goat_metrics(&recs);
        prop_assert_eq!(m.overall.scored + m.overall.unreachable, recs.len() as u32);
        prop_assert!(m.overall.sr.is_finite() && m.overall.spl.is_finite());
        prop_assert!(m.overall.spl <= m.overall.sr + 1e-9);
        prop_assert!((0.0..=100.0).contains(&m.overall.sr));
        let per_goal: u32 = m.by_goal.values().map(|r| r.subtasks).sum();
        prop_assert_eq!(per_goal, recs.len() as u32);
    }
}
