//! Agent benchmarks (crate `scope-agent`): a potential-graph update for 10 frontiers on a
//! 40 × 40 m map, and a GOAT decision prompt build with 20 snapshots and 10 frontiers (target
//! ≤ 1 ms each); and a whole step through the agent's actors (graph memory, estimator, policy,
//! validator: `scope_runtime::actors::agent`) against the same step through the in-driver path
//! (the four machines composed in one `scope_agent::Agent`, its calls made by the driver's
//! task), both through the same gateway and zero-latency surrogate, measured in the same run
//! (target: ≤ 100 µs of added time per step). The figures are printed first (with the ratio to
//! the target), then the criterion benchmarks run. Run with `cargo bench --bench agent`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a bench fails loudly on a broken setup

use criterion::Criterion;
use futures_util::StreamExt as _;
use futures_util::stream::FuturesUnordered;
use scope_agent::graph::{PotentialGraph, Potentials};
use scope_agent::policy::{
    FrontierInput, MemoryObjectView, MemorySnapshot, filter_snapshots, frontier_view,
    snapshot_views,
};
use scope_agent::step::{Agent, Need, StepInput, Task};
use scope_core::InstanceId;
use scope_core::ScopeConfig;
use scope_core::config::VlmImageFormat;
use scope_core::config::{GraphConfig, PolicyConfig};
use scope_map::FrontierId;
use scope_runtime::actors::agent::{AgentActors, AgentSetup, StepRequest};
use scope_runtime::actors::vlm::VlmCaller;
use scope_runtime::driver::NoProgress;
use scope_runtime::messages::RenderFrontier;
use scope_runtime::supervise::{ActorError, FaultPlan};
use scope_vlm::Gateway;
use scope_vlm::encode::ImageEncoder;
use scope_vlm::prompt::{DecisionGoatPrompt, Goal, PromptSet};
use scope_vlm::{Image, ImageId, Sampling};
use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;
use std::time::Instant;

fn frontiers() -> Vec<([f32; 2], Potentials)> {
    (0..10)
        .map(|i| {
            let t = i as f32 * 0.7;
            (
                [20.0 + 15.0 * t.cos(), 20.0 + 15.0 * t.sin()],
                Potentials {
                    p: 1.0 + (i % 5) as f32,
                    sem: 3.0,
                    explore: 4.5,
                    goal: 1.5,
                },
            )
        })
        .collect()
}

fn graph_update(g: &mut PotentialGraph, fs: &[([f32; 2], Potentials)]) {
    for ([x, z], e) in fs {
        g.apply(*x, *z, *e);
    }
    g.visit(20.0, 20.0);
}

/// The baseline of the graph update: a dense update that visits every node of the map for each
/// frontier (what a grid without a radius query does), with the same blending rule.
fn dense_update(nodes: &mut [[f32; 2]], fs: &[([f32; 2], Potentials)], radius_m: f32) {
    let side = (nodes.len() as f64).sqrt() as usize;
    for ([fx, fz], e) in fs {
        for (i, n) in nodes.iter_mut().enumerate() {
            let (x, z) = ((i % side) as f32 + 0.5, (i / side) as f32 + 0.5);
            let d = ((x - fx).powi(2) + (z - fz).powi(2)).sqrt();
            let a = (1.0 - d / radius_m).max(0.0);
            n[0] = (1.0 - a) * n[0] + a * e.p;
            n[1] += a;
        }
    }
}

/// A camera-like 360² frame from the embedded renderer (image encoding input).
fn camera_image() -> Image {
    use scope_core::frame::AgentState;
    let cfg = scope_core::ScopeConfig::default();
    let scene = scope_sim::scene::generate::generate(7, &cfg.scene, &cfg.agent).unwrap();
    let world = scope_sim::sim_world::SimWorld::new(scene, &cfg).unwrap();
    let [cx, cz] = world.scene().rooms[0].rect.center();
    let start = world
        .nav()
        .snap_point(&scope_core::Point3::new(cx, 0.0, cz))
        .unwrap();
    let k = scope_core::PinholeIntrinsics::from_hfov(360, 360, 120.0).unwrap();
    let frame = world
        .render_view(
            &AgentState {
                position: start,
                yaw_rad: 0.7,
            },
            0.0,
            &k,
        )
        .unwrap();
    Image::from_rgb(ImageId(42), 360, 360, frame.rgb).unwrap()
}

fn prompt_inputs() -> (Vec<MemorySnapshot>, Vec<FrontierInput>) {
    let img = |id| Arc::new(Image::reference(ImageId(id)));
    let snaps = (0..20)
        .map(|s| MemorySnapshot {
            view_point_xz: [0.0, 0.0],
            image: img(1000 + s),
            objects: (0..4)
                .map(|o| MemoryObjectView {
                    instance: InstanceId((s * 4 + o) as u32),
                    class: format!("class_{}", (s + o) % 12),
                    crop: Some(img(2000 + s * 4 + o)),
                })
                .collect(),
        })
        .collect();
    let fronts = (0..10)
        .map(|i| FrontierInput {
            id: FrontierId(i),
            position_xz: [i as f32 * 3.0, 5.0],
            image: Some(img(3000 + u64::from(i))),
            detected: Vec::new(),
        })
        .collect();
    (snaps, fronts)
}

fn build_prompt(
    prompts: &PromptSet,
    g: &PotentialGraph,
    snaps: &[MemorySnapshot],
    fronts: &[FrontierInput],
) -> usize {
    let shown = filter_snapshots(snaps, None);
    let cfg = PolicyConfig::default();
    let views = fronts
        .iter()
        .map(|f| {
            frontier_view(
                f,
                Some(g.policy_value(f.position_xz[0], f.position_xz[1])),
                [0.0, 0.0],
                0.0,
                &cfg,
            )
        })
        .collect();
    let p = DecisionGoatPrompt {
        goal: Goal::object("bed"),
        forward: Some(Arc::new(Image::reference(ImageId(1)))),
        snapshots: snapshot_views(snaps, &shown),
        frontiers: views,
        note: None,
    };
    prompts
        .request(&p, Sampling::default())
        .unwrap()
        .parts
        .len()
}

fn time_per_iter(mut f: impl FnMut(), iters: u32) -> f64 {
    f();
    let t = Instant::now();
    for _ in 0..iters {
        f();
    }
    t.elapsed().as_secs_f64() / f64::from(iters)
}

/// A render target for the step bench's estimator: every frontier has its snapshot, so it is
/// never asked (and says so if it is).
struct NoRenders;

impl actix::Actor for NoRenders {
    type Context = actix::Context<Self>;
}

impl actix::Handler<RenderFrontier> for NoRenders {
    type Result = Result<(), ActorError>;

    fn handle(&mut self, _msg: RenderFrontier, _ctx: &mut Self::Context) -> Self::Result {
        Err(ActorError::Agent("the step bench renders nothing".into()))
    }
}

/// Step `s`'s inputs: 20 snapshots and 10 frontiers new at this step (so each gets its
/// potential call), all with snapshots.
fn step_input(s: u32, snaps: &[MemorySnapshot], fronts: &[FrontierInput]) -> StepInput {
    StepInput {
        agent_xz: [s as f32 * 0.5, 0.0],
        agent_yaw_rad: 0.0,
        forward: Some(Arc::new(Image::reference(ImageId(1)))),
        snapshots: snaps.to_vec(),
        frontiers: fronts
            .iter()
            .map(|f| FrontierInput {
                id: FrontierId(f.id.0 + 100 * s),
                ..f.clone()
            })
            .collect(),
    }
}

/// Seconds per step of `steps` steps through the in-driver path: the composed agent, with the
/// driver's task making every call of a step that is ready through the gateway at once and
/// recording what the driver recorded of each (its images' hashes), as the runtime did before
/// the agent's actors owned their state.
async fn in_driver_steps(
    cfg: &ScopeConfig,
    prompts: &Arc<PromptSet>,
    gateway: &Gateway,
    (snaps, fronts): &(Vec<MemorySnapshot>, Vec<FrontierInput>),
    steps: u32,
) -> (f64, u32) {
    let mut agent = Agent::new(
        &cfg.method,
        prompts.clone(),
        Sampling::navigation(&cfg.vlm),
        Task::Goat(Goal::object("bed")),
    );
    let mut calls = 0;
    let t = Instant::now();
    for s in 0..steps {
        agent.start_step(step_input(s, snaps, fronts)).unwrap();
        let mut inflight = FuturesUnordered::new();
        loop {
            while let Some(n) = agent.poll_need() {
                let Need::Vlm { id, request } = n else {
                    panic!("the step bench renders nothing")
                };
                // What the driver records of every call: its transcript (the bench's images are
                // known by id only, so the prompt text alone, as through the actors).
                black_box(scope_vlm::transcript::Transcript::text_only(&request));
                inflight.push(async move {
                    let r = gateway.call(&request).await;
                    (
                        id,
                        r.map(|a| a.response.text.clone())
                            .map_err(|e| e.to_string()),
                    )
                });
            }
            if agent.poll_outcome().is_some() {
                break;
            }
            let (id, text) = inflight.next().await.expect("a step without outcome waits");
            calls += 1;
            agent.handle_vlm(f64::from(s), id, text).unwrap();
        }
    }
    (t.elapsed().as_secs_f64() / f64::from(steps), calls)
}

/// Seconds per step of `steps` steps through the agent's actors, as the episode driver runs
/// them (all four on one arbiter, the driver on the System's runtime).
async fn actor_steps(
    cfg: &ScopeConfig,
    prompts: &Arc<PromptSet>,
    gateway: &Arc<Gateway>,
    (snaps, fronts): &(Vec<MemorySnapshot>, Vec<FrontierInput>),
    steps: u32,
    arbiters: &[actix::ArbiterHandle],
) -> (f64, u32) {
    use actix::Actor as _;
    let render = NoRenders.start().recipient();
    let agent = AgentActors::start(
        AgentSetup {
            method: cfg.method.clone(),
            prompts: prompts.clone(),
            sampling: Sampling::navigation(&cfg.vlm),
            caller: VlmCaller::new(
                gateway.clone(),
                FaultPlan::for_episode(&cfg.runtime.fault, 0),
                Arc::new(NoProgress),
            ),
            render,
            serial: false,
        },
        |_| arbiters[0].clone(),
    );
    agent.new_subtask(&Task::Goat(Goal::object("bed")));
    let (_tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let mut calls = 0;
    let t = Instant::now();
    for s in 0..steps {
        let recs = agent
            .decide(
                StepRequest {
                    parent: tracing::Span::none(),
                    step: s,
                    now_s: f64::from(s),
                    input: step_input(s, snaps, fronts),
                    render_poses: Vec::new(),
                },
                &mut rx,
                Duration::from_secs(60),
            )
            .await
            .unwrap()
            .calls;
        calls += recs.len() as u32;
    }
    let per = t.elapsed().as_secs_f64() / f64::from(steps);
    agent.stop();
    (per, calls)
}

/// The step through the actors against the in-driver path, in alternating rounds.
fn step_overhead() {
    let mut cfg = ScopeConfig::default();
    cfg.vlm.surrogate.time_scale = 0.0;
    cfg.vlm.gateway.requests_per_minute = 0;
    cfg.vlm.gateway.tokens_per_minute = 0;
    let prompts = Arc::new(PromptSet::embedded().unwrap());
    let inputs = prompt_inputs();
    let steps = 40;
    let system = actix::System::new();
    let (mut driver_s, mut actor_s, mut calls) = (Vec::new(), Vec::new(), (0, 0));
    system.block_on(async {
        let gateway = Arc::new(Gateway::from_config(&cfg.vlm).unwrap());
        let arbiters: Vec<actix::Arbiter> = (0..2).map(|_| actix::Arbiter::new()).collect();
        let handles: Vec<actix::ArbiterHandle> =
            arbiters.iter().map(actix::Arbiter::handle).collect();
        for _ in 0..15 {
            let (d, cd) = in_driver_steps(&cfg, &prompts, &gateway, &inputs, steps).await;
            let (a, ca) = actor_steps(&cfg, &prompts, &gateway, &inputs, steps, &handles).await;
            driver_s.push(d);
            actor_s.push(a);
            calls = (cd, ca);
        }
        for a in &arbiters {
            a.stop();
        }
    });
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    // Rounds alternate the two paths; the added time is the median of the rounds' differences
    // (a paired measure: a noisy moment on this shared machine hits both of a round's halves).
    let mut added: Vec<f64> = actor_s.iter().zip(&driver_s).map(|(a, d)| a - d).collect();
    let added_us = median(&mut added) * 1e6;
    let (d, a) = (median(&mut driver_s), median(&mut actor_s));
    println!(
        "agent step, 10 new frontiers, 20 snapshots, zero-latency surrogate ({} / {} calls per {steps} steps): through the actors {:.0} us, in-driver path {:.0} us -> {:+.0} us added per step (target <= 100 us): {}",
        calls.1,
        calls.0,
        a * 1e6,
        d * 1e6,
        added_us,
        if added_us <= 100.0 { "met" } else { "NOT met" }
    );
}

fn main() {
    step_overhead();
    let fs = frontiers();
    let cfg = GraphConfig::default();
    let mut g = PotentialGraph::new(&cfg, (1.0, 5.0));
    // Fill the 40 × 40 m map first so updates land on existing nodes.
    for x in 0..40 {
        for z in 0..40 {
            g.visit(x as f32 + 0.5, z as f32 + 0.5);
        }
    }
    let graph_s = time_per_iter(|| graph_update(&mut g, black_box(&fs)), 2000);
    let mut dense = vec![[3.0f32, 0.0]; 40 * 40];
    let dense_s = time_per_iter(
        || dense_update(black_box(&mut dense), black_box(&fs), cfg.radius_m),
        2000,
    );
    let prompts = PromptSet::embedded().unwrap();
    let (snaps, fronts) = prompt_inputs();
    let prompt_s = time_per_iter(
        || {
            black_box(build_prompt(&prompts, &g, &snaps, &fronts));
        },
        500,
    );
    println!(
        "graph update, 10 frontiers, 40x40 m map: {:.1} us (target 1000 us, {:.3}x of target)",
        graph_s * 1e6,
        graph_s / 1e-3
    );
    println!(
        "  baseline, dense update of every node per frontier: {:.1} us -> the radius update is {:.1}x faster",
        dense_s * 1e6,
        dense_s / graph_s
    );
    println!(
        "decision prompt, 20 snapshots x 4 objects, 10 frontiers: {:.1} us (target 1000 us, {:.3}x of target)",
        prompt_s * 1e6,
        prompt_s / 1e-3
    );
    // Image encoding: the prompt's images go out once each (the encoder caches by id).
    let img = camera_image();
    let enc = |format| {
        let e = ImageEncoder::with(format, 360, 85, 0);
        let mut next = 100_000u64;
        let s = time_per_iter(
            || {
                // A new id every time: the encoder's cache never answers.
                next += 1;
                let fresh = Image::from_rgb(ImageId(next), 360, 360, img.rgb.clone()).unwrap();
                black_box(e.encode(&fresh).unwrap());
            },
            40,
        );
        let bytes = e
            .encode(&Image::from_rgb(ImageId(9), 360, 360, img.rgb.clone()).unwrap())
            .unwrap()
            .len();
        (s, bytes)
    };
    let (jpeg_s, jpeg_b) = enc(VlmImageFormat::Jpeg);
    let (png_s, png_b) = enc(VlmImageFormat::Png);
    let default_png_s = time_per_iter(
        || {
            let mut out = Vec::new();
            let enc = image::codecs::png::PngEncoder::new(&mut out);
            image::ImageEncoder::write_image(
                enc,
                &img.rgb,
                360,
                360,
                image::ExtendedColorType::Rgb8,
            )
            .unwrap();
            black_box(out.len());
        },
        10,
    );
    println!(
        "image encoding, rendered 360² frame: JPEG q85 (the default) {:.2} ms, {} kB; PNG fast {:.2} ms, {} kB; baseline PNG at the image crate's default level {:.2} ms -> JPEG takes {:.1}x the baseline's time for {:.1}x fewer bytes than PNG fast",
        jpeg_s * 1e3,
        jpeg_b / 1000,
        png_s * 1e3,
        png_b / 1000,
        default_png_s * 1e3,
        jpeg_s / default_png_s,
        png_b as f64 / jpeg_b.max(1) as f64
    );
    println!(
        "decision prompt + encoding its 31 images once (JPEG): {:.1} ms; later steps hit the cache for images already sent",
        (prompt_s + 31.0 * jpeg_s) * 1e3
    );

    let mut c = Criterion::default().configure_from_args();
    c.bench_function("graph_update_10_frontiers_40m", |b| {
        b.iter(|| graph_update(&mut g, black_box(&fs)))
    });
    c.bench_function("decision_prompt_20_snapshots_10_frontiers", |b| {
        b.iter(|| black_box(build_prompt(&prompts, &g, &snaps, &fronts)))
    });
    c.final_summary();
}
