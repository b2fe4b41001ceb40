//! Exploration without a VLM: a nearest-frontier loop in generated houses.
//!
//! This tests mapping, frontiers and planning together against the simulator's ground truth:
//! the agent observes with the embedded renderer, integrates the depth into its own map, extracts
//! frontiers, plans on its own map (never the simulator's navigable grid) to the nearest frontier
//! (geodesic on its own map) and hops at most `agent.max_hop_m` per step through
//! `World::move_towards`. Ground truth is used only to pick a start on the largest navigable
//! component and to measure coverage: the fraction of the ground-truth navigable floor
//! reachable from the start (5 cm cells) whose map cell the agent has explored.
//!
//! To keep the test fast the views are rendered at 160² (still 120° HFOV, camera 1.5 m, −30°):
//! integration then uses a pixel stride of 1, i.e. the same rule as at 1280² on a coarser image.
//! Step 0 observes 7 views 40° apart, later steps 3 views 60° apart (forward last), as
//! METHOD.md §2 says. Seeds run in parallel with rayon. A frontier is given up when the agent
//! stood at its navigation point facing it and it survived the next observation, when no hop
//! brings the agent 0.25 m closer to it for 3 steps, or when the world refuses the move.
//!
//! Debug aids: `SCOPE_MAP_SEEDS=4,7` runs only those seeds; `SCOPE_MAP_TOPDOWN_DIR=DIR` writes
//! each run's top-down map (ground-truth reachable floor never explored in magenta) and logs why
//! frontiers were given up.

#![allow(clippy::unwrap_used)] // a test fails loudly on a broken setup

use rayon::prelude::*;
use scope_core::config::ScopeConfig;
use scope_core::frame::{AgentState, yaw_towards};
use scope_core::world::{FrameBuffers, World};
use scope_core::{PinholeIntrinsics, Point3};
use scope_map::{FreeSpaceMap, FrontierId, FrontierTracker, PlanningGrid};
use scope_sim::sim_world::SimWorld;
use std::collections::HashSet;

/// What one exploration run reached.
#[derive(Debug)]
struct Outcome {
    seed: u64,
    coverage: f32,
    steps: u32,
    area_m2: f32,
    budget: u32,
    frontiers_left: usize,
}

/// The test's step budget: the exploration time of a GOAT episode of 5 subtasks, each with the
/// METHOD.md §1 budget max(50, 2·√area) — memory persists across subtasks, so this is how long
/// an agent gets to know a house.
fn budget(area_m2: f32) -> u32 {
    5 * (50f32.max(2.0 * area_m2.sqrt())) as u32
}

fn start_of(world: &SimWorld) -> Point3 {
    let nav = world.nav();
    let labels = nav.components();
    let best = (1..=nav.component_count() as u32)
        .max_by_key(|l| nav.component_cells(*l))
        .unwrap_or(1);
    let cells: Vec<usize> = (0..labels.len()).filter(|i| labels[*i] == best).collect();
    let (sx, sz) = cells.iter().fold((0.0, 0.0), |(a, b), i| {
        let p = nav.cell_center(i % nav.width(), i / nav.width());
        (a + p.x, b + p.z)
    });
    let c = Point3::new(
        sx / cells.len() as f32,
        nav.floor_y(),
        sz / cells.len() as f32,
    );
    cells
        .iter()
        .map(|i| nav.cell_center(i % nav.width(), i / nav.width()))
        .min_by(|a, b| (a - c).norm().total_cmp(&(b - c).norm()))
        .unwrap()
}

fn debug(seed: u64, step: u32, id: FrontierId, what: &str) {
    if std::env::var_os("SCOPE_MAP_TOPDOWN_DIR").is_some() {
        eprintln!("seed {seed} step {step}: frontier {id} {what}");
    }
}

fn explore(seed: u64) -> Outcome {
    let cfg = ScopeConfig::default();
    let scene = scope_sim::scene::generate::generate(seed, &cfg.scene, &cfg.agent).unwrap();
    let world = SimWorld::new(scene, &cfg).unwrap();
    let k = PinholeIntrinsics::from_hfov(160, 160, cfg.agent.hfov_deg).unwrap();
    let mut rgb = vec![0u8; k.pixel_count() * 3];
    let mut depth = vec![0f32; k.pixel_count()];
    let mut inst = vec![0u32; k.pixel_count()];
    let mut agent = AgentState {
        position: start_of(&world),
        yaw_rad: 0.0,
    };
    let mut map = FreeSpaceMap::new(&cfg.map, &cfg.agent, &agent.position).unwrap();
    let mut tracker = FrontierTracker::new(&cfg.map.frontier);
    let mut done: HashSet<FrontierId> = HashSet::new();
    let area = world.navigable_area_m2();
    let budget = budget(area);
    let tilt = cfg.agent.camera_tilt_deg.to_radians();
    let mut steps = 0;
    let mut frontiers_left = 0;
    let mut trajectory = vec![agent.position];
    let mut progress: Option<(FrontierId, f32, u32)> = None;
    for step in 0..budget {
        steps = step + 1;
        let offsets: &[f32] = if step == 0 {
            &[-120.0, -80.0, -40.0, 40.0, 80.0, 120.0, 0.0]
        } else {
            &[-60.0, 60.0, 0.0]
        };
        for off in offsets {
            let pose = agent.camera_pose(cfg.agent.camera_height_m, off.to_radians(), tilt);
            world
                .render(
                    &pose,
                    &k,
                    FrameBuffers {
                        rgb: &mut rgb,
                        depth_m: &mut depth,
                        instance: &mut inst,
                    },
                )
                .unwrap();
            map.integrate(&depth, &k, &pose).unwrap();
        }
        let occ = map.occupancy(&agent.position);
        tracker.update(&occ, &agent.position, step);
        let pg = PlanningGrid::build(&occ, &cfg.map.planning);
        let Ok(field) = pg.distances_from(&agent.position) else {
            break;
        };
        let choice = tracker
            .frontiers()
            .iter()
            .filter(|f| !done.contains(&f.id))
            .filter_map(|f| {
                let c = pg.snap(&f.nav_point)?;
                Some((field.distance(c)?, f.id, c))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        frontiers_left = tracker.frontiers().len() - done.len().min(tracker.frontiers().len());
        let Some((dist, id, goal)) = choice else {
            break;
        };
        // No progress towards the same frontier for 3 steps: give it up (e.g. a corridor that
        // only looks passable from afar, or a goal the world will not let us reach).
        match &mut progress {
            Some((pid, best, stalls)) if *pid == id => {
                if dist < *best - 0.25 {
                    *best = dist;
                    *stalls = 0;
                } else {
                    *stalls += 1;
                    if *stalls >= 3 {
                        debug(seed, step, id, "stalled");
                        done.insert(id);
                    }
                }
            }
            _ => progress = Some((id, dist, 0)),
        }
        let path = pg.path_in(&field, &agent.position, goal).unwrap();
        let target = path.step_target(cfg.agent.max_hop_m);
        let from = agent.position;
        match world.move_towards(&from, &target, cfg.agent.max_hop_m) {
            Ok(out) => {
                if (out.position - from).norm() < 0.05 {
                    debug(seed, step, id, "no move");
                    done.insert(id);
                }
                agent.position = out.position;
            }
            Err(e) => {
                debug(seed, step, id, &format!("move error {e}"));
                done.insert(id);
            }
        }
        if (target - from).norm() > 1e-3 {
            agent.yaw_rad = yaw_towards(&from, &target);
        }
        if dist <= cfg.agent.max_hop_m + 0.05 {
            // Arrived at the navigation point: face the frontier, so the next observation looks
            // at it; if it survives that with the same id, it cannot be explored from here.
            if let Some(f) = tracker.get(id) {
                agent.yaw_rad = yaw_towards(&agent.position, &f.centroid);
            }
            debug(seed, step, id, "arrived");
            done.insert(id);
        }
        map.mark_explored_near(&agent.position);
        trajectory.push(agent.position);
    }
    // Coverage against the ground truth.
    let occ = map.occupancy(&agent.position);
    let nav = world.nav();
    let reach = nav.reachable_from(&start_of(&world)).unwrap();
    let (mut total, mut seen) = (0usize, 0usize);
    for (i, r) in reach.iter().enumerate() {
        if !*r {
            continue;
        }
        total += 1;
        let p = nav.cell_center(i % nav.width(), i / nav.width());
        if occ.is_explored(occ.cell_of(&p)) {
            seen += 1;
        }
    }
    if let Ok(dir) = std::env::var("SCOPE_MAP_TOPDOWN_DIR") {
        // Debug aid: our map, with ground-truth reachable cells we never explored in magenta.
        let mut img = scope_map::topdown::render_topdown(
            &scope_map::topdown::TopDownLayers {
                occupancy: &occ,
                frontiers: tracker.frontiers(),
                objects: &[],
                trajectory: &trajectory,
                agent: Some(agent.position),
                scalar: None,
            },
            4,
        );
        for (i, r) in reach.iter().enumerate() {
            let p = nav.cell_center(i % nav.width(), i / nav.width());
            let c = occ.cell_of(&p);
            if *r && !occ.is_explored(c) && occ.window.contains(c) {
                let x = ((p.x / occ.window.cell_m - occ.window.min.x as f32) * 4.0) as u32;
                let y = ((p.z / occ.window.cell_m - occ.window.min.z as f32) * 4.0) as u32;
                if x < img.width() && y < img.height() {
                    img.put_pixel(x, y, image::Rgb([220, 0, 220]));
                }
            }
        }
        let png = scope_map::topdown::encode_png(&img).unwrap();
        std::fs::write(format!("{dir}/explore-{seed}.png"), png).unwrap();
    }
    Outcome {
        seed,
        coverage: seen as f32 / total.max(1) as f32,
        steps,
        area_m2: area,
        budget,
        frontiers_left,
    }
}

/// The seeds to explore: `SCOPE_MAP_SEEDS` (comma-separated) when set, else 0..10.
///
/// # Errors
/// A message naming the variable and the bad entry: an empty or unparsable value never means
/// zero seeds (a test that explores nothing cannot fail).
fn seeds_from(var: Option<&str>) -> Result<Vec<u64>, String> {
    let Some(text) = var else {
        return Ok((0..10).collect());
    };
    let seeds = text
        .split(',')
        .map(|x| {
            x.trim().parse::<u64>().map_err(|e| {
                format!(
                    "SCOPE_MAP_SEEDS={text:?}: `{}` is not a seed: {e}",
                    x.trim()
                )
            })
        })
        .collect::<Result<Vec<u64>, String>>()?;
    Ok(seeds)
}

#[test]
fn map_seeds_parse_or_fail() {
    assert_eq!(seeds_from(None).unwrap(), (0..10).collect::<Vec<_>>());
    assert_eq!(seeds_from(Some("4, 7")).unwrap(), [4, 7]);
    for bad in ["", " ", "4,,7", "x", "4;7"] {
        let e = seeds_from(Some(bad)).unwrap_err();
        assert!(e.contains("SCOPE_MAP_SEEDS"), "{bad:?}: {e}");
    }
}

#[test]
fn nearest_frontier_explores_ten_generated_houses() {
    let seeds = seeds_from(std::env::var("SCOPE_MAP_SEEDS").ok().as_deref())
        .unwrap_or_else(|e| panic!("{e}"));
    let outcomes: Vec<Outcome> = seeds.into_par_iter().map(explore).collect();
    for o in &outcomes {
        eprintln!(
            "seed {:2}: coverage {:5.1}% in {:3} steps (budget {}, {:.0} m², {} frontiers left)",
            o.seed,
            100.0 * o.coverage,
            o.steps,
            o.budget,
            o.area_m2,
            o.frontiers_left
        );
    }
    let bad: Vec<&Outcome> = outcomes.iter().filter(|o| o.coverage < 0.9).collect();
    assert!(bad.is_empty(), "below 90% coverage: {bad:?}");
}
