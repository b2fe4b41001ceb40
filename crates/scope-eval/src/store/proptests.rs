//! Property tests of the result store: arbitrary episodes read back exactly as recorded.

use super::tests::{run_row, tmp};
use super::*;
use proptest::prelude::*;
use scope_runtime::record::{
    DecisionRow, EpisodeRecord, EpisodeStatus, SubtaskEnd, SubtaskRecord, VlmUsage,
};
use scope_runtime::spec::{Benchmark, GoalKindTag};

fn opt<T: std::fmt::Debug + Clone>(
    s: impl Strategy<Value = T>,
) -> impl Strategy<Value = Option<T>> {
    proptest::option::of(s)
}

fn decision() -> impl Strategy<Value = DecisionRow> {
    (
        any::<u32>(),
        1u32..6,
        ".{0,12}",
        opt(0.0f32..=100.0),
        opt("(confirm|reject|unclear)"),
        ".{0,20}",
    )
        .prop_map(
            |(step, attempt, choice, confidence, verdict, reason)| DecisionRow {
                step,
                attempt,
                choice,
                confidence,
                verdict,
                reason,
                potentials: vec![(step % 7, 2.5), (3, f32::MIN_POSITIVE)],
            },
        )
}

fn subtask_strategy() -> impl Strategy<Value = SubtaskRecord> {
    let ends = prop_oneof![
        Just(SubtaskEnd::Reached),
        Just(SubtaskEnd::Answered),
        Just(SubtaskEnd::Budget),
        Just(SubtaskEnd::AttemptsExhausted),
        Just(SubtaskEnd::NoOptions),
        Just(SubtaskEnd::RejectedAtLimit),
        Just(SubtaskEnd::Unreachable),
    ];
    let goals = prop_oneof![
        Just(GoalKindTag::Object),
        Just(GoalKindTag::Description),
        Just(GoalKindTag::Image),
        Just(GoalKindTag::Question),
    ];
    let head = (
        goals,
        ".{0,30}",
        opt(any::<bool>()),
        opt(0.0f64..=1.0),
        opt(-1.0e6f32..1.0e6),
        opt(-1.0e6f32..1.0e6),
        -1.0e6f32..1.0e6,
        any::<u32>(),
        any::<u32>(),
        ends,
    );
    let tail = (
        opt(any::<u32>()),
        opt(any::<bool>()),
        opt(0.0f32..=100.0),
        any::<bool>(),
        opt(".{0,20}"),
        opt(".{0,20}"),
        proptest::collection::vec(proptest::array::uniform3(-1.0e4f32..1.0e4), 0..6),
        proptest::collection::vec(decision(), 0..5),
        (
            proptest::collection::btree_map("[a-z-]{1,12}", 0u32..1000, 0..4),
            any::<u64>(),
            any::<u64>(),
            0.0f64..1.0e3,
            0.0f64..1.0e5,
            0.0f64..1.0e5,
        ),
    );
    (head, tail).prop_map(
        |(
            (goal_type, goal, success, spl, d_gt_m, final_distance_m, path_m, steps, budget, end),
            (chosen, correct, conf, forced, answer, reference, trajectory, decisions, vlm),
        )| {
            let (calls, prompt_tokens, completion_tokens, cost_usd, latency_s, critical_s) = vlm;
            SubtaskRecord {
                episode_index: 0,
                episode_id: String::new(),
                scene: String::new(),
                subtask: 0,
                goal_type,
                goal,
                success,
                spl,
                d_gt_m,
                final_distance_m,
                path_m,
                steps,
                budget,
                end,
                chosen_instance: chosen,
                chosen_correct: correct,
                final_confidence: conf,
                forced,
                answer,
                reference_answer: reference,
                trajectory,
                decisions,
                vlm: VlmUsage {
                    failed: calls.iter().map(|(k, v)| (k.clone(), v / 2)).collect(),
                    calls,
                    prompt_tokens,
                    completion_tokens,
                    cost_usd,
                    latency_s,
                    critical_s,
                },
                agent_map_png: (steps % 3 == 0).then(|| vec![0x89, b'P', 0, 255]),
            }
        },
    )
}

fn episode_strategy() -> impl Strategy<Value = EpisodeRecord> {
    (
        any::<u32>(),
        ".{0,16}",
        "[a-z0-9-]{1,16}",
        any::<bool>(),
        opt(".{0,40}"),
        proptest::collection::vec(subtask_strategy(), 0..6),
        any::<u32>(),
        0.0f64..1.0e6,
        0usize..(1 << 40),
    )
        .prop_map(
            |(index, id, scene, aeqa, failed, subs, steps, wall_s, map_bytes)| {
                let subtasks = subs
                    .into_iter()
                    .enumerate()
                    .map(|(i, mut s)| {
                        s.episode_index = index;
                        s.episode_id = id.clone();
                        s.scene = scene.clone();
                        s.subtask = i * 3; // gaps are fine
                        s
                    })
                    .collect();
                EpisodeRecord {
                    index,
                    id,
                    scene,
                    benchmark: if aeqa {
                        Benchmark::Aeqa
                    } else {
                        Benchmark::Goat
                    },
                    status: failed.map_or(EpisodeStatus::Finished, EpisodeStatus::Failed),
                    subtasks,
                    steps,
                    wall_s,
                    map_bytes,
                    exchanges: Vec::new(),
                    views: Vec::new(),
                    images: Vec::new(),
                }
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]
    #[test]
    fn episodes_round_trip(eps in proptest::collection::vec(episode_strategy(), 1..4)) {
        let (_dir, path) = tmp();
        let mut store = Store::open(&path).unwrap();
        store.create_run(&run_row("p")).unwrap();
        let mut expected: Vec<EpisodeRecord> = Vec::new();
        for ep in eps {
            if expected.iter().any(|e| e.index == ep.index) {
                continue;
            }
            store.record_episode("p", &ep, &[]).unwrap();
            expected.push(ep);
        }
        expected.sort_by_key(|e| e.index);
        prop_assert_eq!(store.episodes("p").unwrap(), expected);
    }
}
