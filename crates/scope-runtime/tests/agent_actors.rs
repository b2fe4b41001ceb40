//! The agent's four actors on their own (no world, no driver): a step through
//! `AgentActors::decide` gives the report the composed in-driver `Agent` gives for the same
//! inputs and answers, with the same calls in the same canonical order; the serial schedule
//! keeps one call in flight, the concurrent one many; renders asked of the env go out and
//! their snapshots, forwarded as the driver forwards them, reach the estimate; a replayed
//! step, whose answers are instant, still shows its decision every snapshot; a panic in one
//! actor's call fails the step naming that actor.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test fails loudly on a broken setup

use actix::prelude::*;
use scope_agent::policy::{FrontierInput, MemoryObjectView, MemorySnapshot};
use scope_agent::step::{Agent, CallId, Need, StepInput, StepReport, Task};
use scope_core::InstanceId;
use scope_core::config::{CassetteMode, ScopeConfig};
use scope_map::FrontierId;
use scope_runtime::actors::agent::{AgentActors, AgentSetup, Decided, StepRequest};
use scope_runtime::actors::vlm::VlmCaller;
use scope_runtime::driver::{Progress, ProgressEvent};
use scope_runtime::messages::{DriverEvent, RenderFrontier};
use scope_runtime::supervise::{ActorError, FaultPlan};
use scope_vlm::prompt::{Goal, PromptSet};
use scope_vlm::{Gateway, Image, ImageId, Sampling};
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::mpsc::{UnboundedSender, unbounded_channel};

/// Calls in flight now and at most.
#[derive(Debug, Default)]
struct InFlight {
    now: AtomicI64,
    peak: AtomicI64,
}

impl Progress for InFlight {
    fn event(&self, e: ProgressEvent<'_>) {
        match e {
            ProgressEvent::CallStarted(_) => {
                let n = self.now.fetch_add(1, Ordering::SeqCst) + 1;
                self.peak.fetch_max(n, Ordering::SeqCst);
            }
            ProgressEvent::CallFinished { .. } => {
                self.now.fetch_sub(1, Ordering::SeqCst);
            }
            _ => {}
        }
    }
}

/// The env stand-in: answers every render and, like the frontier actor, sends the driver the
/// frontier's snapshot (an image whose id names the frontier).
struct Renders {
    inbox: UnboundedSender<DriverEvent>,
    asked: Arc<Mutex<Vec<FrontierId>>>,
}

impl Actor for Renders {
    type Context = Context<Self>;
}

impl Handler<RenderFrontier> for Renders {
    type Result = Result<(), ActorError>;

    fn handle(&mut self, msg: RenderFrontier, _ctx: &mut Context<Self>) -> Self::Result {
        self.asked.lock().unwrap().push(msg.frontier);
        let _ = self.inbox.send(DriverEvent::FrontierImage {
            frontier: msg.frontier,
            image: Some(snapshot_of(msg.frontier)),
            detected: Vec::new(),
        });
        Ok(())
    }
}

fn img(id: u64) -> Arc<Image> {
    Arc::new(Image::reference(ImageId(id)))
}

fn snapshot_of(f: FrontierId) -> Arc<Image> {
    img(500 + u64::from(f.0))
}

/// A step with two snapshots, four frontiers (the odd ones without a snapshot yet).
fn input() -> StepInput {
    StepInput {
        agent_xz: [0.0, 0.0],
        agent_yaw_rad: 0.0,
        forward: Some(img(1)),
        snapshots: (0..2)
            .map(|s| MemorySnapshot {
                view_point_xz: [0.0, 0.0],
                image: img(10 + s),
                objects: vec![MemoryObjectView {
                    instance: InstanceId(7 + s as u32),
                    class: if s == 0 { "bed" } else { "lamp" }.into(),
                    crop: Some(img(20 + s)),
                }],
            })
            .collect(),
        frontiers: (0..4)
            .map(|i| FrontierInput {
                id: FrontierId(i),
                position_xz: [i as f32 * 1.5, -2.0],
                image: (i % 2 == 0).then(|| img(100 + u64::from(i))),
                detected: Vec::new(),
            })
            .collect(),
    }
}

/// The surrogate with a few milliseconds of latency, so calls made together overlap.
fn cfg() -> ScopeConfig {
    let mut cfg = ScopeConfig::default();
    cfg.vlm.surrogate.time_scale = 0.002;
    cfg
}

/// The step through the composed agent, answering from the same gateway, renders answered
/// with the same snapshots: the in-driver reference.
async fn in_driver(cfg: &ScopeConfig, gateway: &Gateway) -> (StepReport, Vec<(CallId, String)>) {
    let mut agent = Agent::new(
        &cfg.method,
        Arc::new(PromptSet::embedded().unwrap()),
        Sampling::navigation(&cfg.vlm),
        Task::Goat(Goal::object("bed")),
    );
    agent.start_step(input()).unwrap();
    let mut calls = Vec::new();
    loop {
        if let Some(r) = agent.poll_outcome() {
            calls.sort();
            return (r, calls);
        }
        match agent
            .poll_need()
            .expect("a step without outcome needs something")
        {
            Need::Render { id, frontier } => {
                agent
                    .handle_render(id, Some(snapshot_of(frontier)), Vec::new())
                    .unwrap();
            }
            Need::Vlm { id, request } => {
                let text = gateway
                    .call(&request)
                    .await
                    .map(|a| a.response.text.clone())
                    .map_err(|e| e.to_string());
                calls.push((id, text.clone().unwrap_or_default()));
                agent.handle_vlm(0.0, id, text).unwrap();
            }
        }
    }
}

/// What one step through the actors gave.
struct Outcome {
    /// The step's result.
    result: Result<Decided, ActorError>,
    /// The most calls in flight at once.
    peak: i64,
    /// The frontiers the env was asked to render.
    asked: Vec<FrontierId>,
    /// The in-driver agent's report and calls for the same step.
    reference: (StepReport, Vec<(CallId, String)>),
}

/// One step through the actors with `fault` and `serial`.
fn through_actors(cfg: &ScopeConfig, serial: bool, fault: FaultPlan) -> Outcome {
    let system = System::new();
    system.block_on(async {
        let gateway = Arc::new(Gateway::from_config(&cfg.vlm).unwrap());
        let reference = in_driver(cfg, &gateway).await;
        let (tx, mut rx) = unbounded_channel();
        let asked = Arc::new(Mutex::new(Vec::new()));
        let render = Renders {
            inbox: tx,
            asked: asked.clone(),
        }
        .start()
        .recipient();
        let inflight = Arc::new(InFlight::default());
        let arbiter = Arbiter::new();
        let agent = AgentActors::start(
            AgentSetup {
                method: cfg.method.clone(),
                prompts: Arc::new(PromptSet::embedded().unwrap()),
                sampling: Sampling::navigation(&cfg.vlm),
                caller: VlmCaller::new(gateway.clone(), fault, inflight.clone()),
                render,
                serial,
            },
            |_| arbiter.handle(),
        );
        agent.new_subtask(&Task::Goat(Goal::object("bed")));
        let poses = input()
            .frontiers
            .iter()
            .filter(|f| f.image.is_none())
            .map(|f| (f.id, scope_core::Pose::identity()))
            .collect();
        let out = agent
            .decide(
                StepRequest {
                    parent: tracing::Span::none(),
                    step: 0,
                    now_s: 0.0,
                    input: input(),
                    render_poses: poses,
                },
                &mut rx,
                Duration::from_secs(30),
            )
            .await;
        agent.stop();
        arbiter.stop();
        let peak = inflight.peak.load(Ordering::SeqCst);
        let asked = asked.lock().unwrap().clone();
        Outcome {
            result: out,
            peak,
            asked,
            reference,
        }
    })
}

#[test]
fn a_step_through_the_actors_matches_the_in_driver_agent_under_either_schedule() {
    let cfg = cfg();
    for serial in [false, true] {
        let Outcome {
            result,
            peak,
            asked,
            reference: (want, want_calls),
        } = through_actors(&cfg, serial, FaultPlan::default());
        let Decided {
            report,
            mut calls,
            rendered,
        } = result.unwrap();
        assert_eq!(report, want, "serial = {serial}");
        calls.sort_by_key(|c| c.id);
        let got: Vec<(CallId, String)> = calls
            .iter()
            .map(|c| (c.id, c.outcome.text.clone().unwrap_or_default()))
            .collect();
        assert_eq!(
            got, want_calls,
            "serial = {serial}: the same calls and answers"
        );
        assert!(
            got.iter()
                .filter(|(id, _)| matches!(id, CallId::Potential { .. }))
                .count()
                >= 4,
            "every frontier was estimated: {got:?}"
        );
        assert_eq!(
            asked,
            vec![FrontierId(1), FrontierId(3)],
            "the frontiers without a snapshot were rendered"
        );
        assert_eq!(
            rendered
                .iter()
                .map(|(f, _)| *f)
                .collect::<std::collections::BTreeSet<_>>(),
            [FrontierId(1), FrontierId(3)].into(),
            "and their snapshots came back with the step"
        );
        if serial {
            assert_eq!(peak, 1, "serial: one call in flight at a time");
        } else {
            assert!(
                peak >= 4,
                "concurrent: the estimate phase's calls together ({peak})"
            );
        }
    }
}

#[test]
fn a_panic_in_an_actors_call_fails_the_step_naming_the_actor() {
    for actor in ["potential", "policy"] {
        let mut cfg = cfg();
        cfg.runtime.fault.panic_episode = 0;
        cfg.runtime.fault.panic_actor = actor.into();
        cfg.runtime.fault.panic_step = 0;
        let fault = FaultPlan::for_episode(&cfg.runtime.fault, 0);
        match through_actors(&cfg, false, fault).result {
            Err(ActorError::Panicked { actor: a, message }) => {
                assert_eq!(a, actor);
                assert!(message.contains("injected fault"), "{message}");
            }
            other => panic!("{actor}: {other:?}"),
        }
    }
}

#[test]
fn a_replayed_step_still_shows_its_decision_every_snapshot() {
    // A replayed answer is instant, so the estimate phase can close right after the estimator
    // has the last frontier's snapshot. The policy gets each snapshot first, so the close never
    // overtakes one in its mailbox. The other way round the decision was sometimes made
    // without that snapshot (another report, or a request the cassette does not hold): with the
    // two sends swapped this test failed 5 times in 5, within the first 80-411 replays.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("step.jsonl");
    let mut record = cfg();
    record.vlm.gateway.cassette = CassetteMode::Record;
    record.vlm.gateway.cassette_path = path.display().to_string();
    let recorded = through_actors(&record, false, FaultPlan::default())
        .result
        .unwrap();
    let mut replay = cfg();
    replay.vlm.gateway.cassette = CassetteMode::Replay;
    replay.vlm.gateway.cassette_path = path.display().to_string();
    for i in 0..2000 {
        let Decided { report, .. } = through_actors(&replay, false, FaultPlan::default())
            .result
            .unwrap_or_else(|e| panic!("replay {i}: {e}"));
        assert_eq!(report, recorded.report, "replay {i}");
    }
}
