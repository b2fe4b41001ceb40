//! Free-space map tests: carving against the brute-force voxel rule, carving in box rooms,
//! explored area, growth, bad inputs.

use super::*;
use proptest::prelude::*;
use scope_core::config::ScopeConfig;
use scope_core::frame::camera_pose;

/// Planar depth image of an empty axis-aligned box room `[x0,x1] × [0,hgt] × [z0,z1]` seen by
/// a camera at `pose` (the inside of the box: every ray hits a wall, the floor or the
/// ceiling).
pub(crate) fn box_room_depth(
    k: &PinholeIntrinsics,
    pose: &Pose,
    room: ([f32; 2], [f32; 2], f32),
) -> Vec<f32> {
    let ([x0, x1], [z0, z1], hgt) = room;
    let o = pose.translation.vector;
    let mut out = vec![0.0; k.pixel_count()];
    for v in 0..k.height {
        for u in 0..k.width {
            let d = pose.rotation * k.ray_dir(u, v); // planar depth 1 per unit
            let mut t = f32::INFINITY;
            for (a, lo, hi) in [(0, x0, x1), (1, 0.0, hgt), (2, z0, z1)] {
                if d[a] > 1e-9 {
                    t = t.min((hi - o[a]) / d[a]);
                } else if d[a] < -1e-9 {
                    t = t.min((lo - o[a]) / d[a]);
                }
            }
            out[(v * k.width + u) as usize] = t;
        }
    }
    out
}

/// The reference rule applied voxel by voxel: project each voxel centre, compare with the
/// depth of the pixel it lands on. Returns the set of (cell, layer) it carves.
pub(crate) fn brute_force_carve(
    map: &FreeSpaceMap,
    depth: &[f32],
    k: &PinholeIntrinsics,
    pose: &Pose,
) -> Vec<(Cell, usize)> {
    let inv = pose.inverse();
    let cfg = map.config();
    let mut out = Vec::new();
    for i in 0..map.window().len() {
        let c = map.window().cell(i);
        for l in 0..map.layers() {
            let y = map.floor_y() + cfg.min_height_m + (l as f32 + 0.5) * cfg.voxel_m;
            let p = c.center(cfg.voxel_m, y);
            let pc = inv * p;
            let Some((pu, pv)) = k.project(&pc.coords) else {
                continue;
            };
            if pu < 0.0 || pv < 0.0 || pu >= k.width as f32 || pv >= k.height as f32 {
                continue;
            }
            let d = depth[pv as usize * k.width as usize + pu as usize];
            let z = -pc.z;
            if d > 0.0 && z < cfg.max_range_m && z < d - cfg.carve_margin_voxels * cfg.voxel_m {
                out.push((c, l));
            }
        }
    }
    out
}

fn fresh(start: Point3) -> (ScopeConfig, FreeSpaceMap) {
    let mut cfg = ScopeConfig::default();
    cfg.map.start_disc_radius_m = 0.0;
    let m = FreeSpaceMap::new(&cfg.map, &cfg.agent, &start).unwrap();
    (cfg, m)
}

#[test]
fn layers_and_slices() {
    let (_, m) = fresh(Point3::origin());
    assert_eq!(m.layers(), 37);
    assert_eq!(m.floor_layer, 1); // [-0.1, 0.0)
    assert_eq!(m.nav_layer, 4); // [0.2, 0.3)
}

/// Integrates one box-room frame into a fresh map and checks that the voxels it carves are
/// those the brute-force rule carves, up to rounding at exact ties; returns how many the rule
/// carves.
fn carves_exactly_the_rule(
    size: u32,
    room: ([f32; 2], [f32; 2], f32),
    at: Point3,
    yaw: f32,
    hole: Option<(u32, u32)>,
) -> usize {
    let (cfg, mut m) = fresh(Point3::new(at.x, 0.0, at.z));
    let k = PinholeIntrinsics::from_hfov(size, size, 120.0).unwrap();
    let pose = camera_pose(&at, yaw, 1.5, cfg.agent.camera_tilt_deg.to_radians());
    let mut depth = box_room_depth(&k, &pose, room);
    // Pixels without a surface: a square of zeros and one of NaNs.
    if let Some((u0, side)) = hole {
        for v in u0..u0 + side {
            for u in u0..u0 + side {
                depth[(v * size + u) as usize] = 0.0;
                depth[((v + side) * size + u + side) as usize] = f32::NAN;
            }
        }
    }
    let stats = m.integrate(&depth, &k, &pose).unwrap();
    let reference = brute_force_carve(&m, &depth, &k, &pose);
    let set: std::collections::HashSet<(Cell, usize)> = reference.iter().copied().collect();
    let case = format!("{size}² at {at:?}, yaw {yaw}, holes {hole:?}");
    // A voxel may differ from the brute force only where the rule is decided by the last bits
    // of rounding (its camera-frame centre is computed incrementally here, directly there):
    // a centre on a pixel boundary, or at the margin in front of its pixel's depth.
    let inv = pose.inverse();
    let cfg = &cfg.map;
    let tie = |c: Cell, l: usize| {
        let y = m.floor_y() + cfg.min_height_m + (l as f32 + 0.5) * cfg.voxel_m;
        let pc = inv * c.center(cfg.voxel_m, y);
        let Some((pu, pv)) = k.project(&pc.coords) else {
            return false;
        };
        let on_edge = |p: f32| (p - p.round()).abs() < 1e-3;
        let inside = pu >= 0.0 && pv >= 0.0 && pu < k.width as f32 && pv < k.height as f32;
        let at_margin = inside && {
            let d = depth[pv as usize * k.width as usize + pu as usize];
            (-pc.z - (d - cfg.carve_margin_voxels * cfg.voxel_m)).abs() < 1e-4
        };
        on_edge(pu) || on_edge(pv) || at_margin || (-pc.z - cfg.max_range_m).abs() < 1e-4
    };
    let missed: Vec<_> = reference
        .iter()
        .filter(|(c, l)| !m.is_free(*c, *l))
        .copied()
        .collect();
    let extra: Vec<_> = (0..m.window().len())
        .flat_map(|i| (0..m.layers()).map(move |l| (i, l)))
        .map(|(i, l)| (m.window().cell(i), l))
        .filter(|(c, l)| m.is_free(*c, *l) && !set.contains(&(*c, *l)))
        .collect();
    let untied = missed
        .iter()
        .chain(&extra)
        .filter(|(c, l)| !tie(*c, *l))
        .count();
    assert_eq!(
        untied, 0,
        "{case}: {missed:?} missed, {extra:?} carved against the rule"
    );
    let ties = missed.len() + extra.len();
    assert!(
        ties * 1000 <= reference.len(),
        "{case}: {ties} ties of {}",
        reference.len()
    );
    assert_eq!(
        m.free_voxels() + missed.len(),
        reference.len() + extra.len()
    );
    // Every voxel tested lies in a column of the footprint, and there are fewer of them than
    // the map has.
    assert!(stats.voxel_tests <= stats.columns * m.layers());
    assert!(stats.columns < m.window().len(), "{stats:?}");
    reference.len()
}

#[test]
fn carving_is_the_voxel_rule() {
    // A 6 × 6 m room, camera at its centre, the agent's camera (1.5 m, −30°), 320² at 120°.
    let room = ([-3.0, 3.0], [-3.0, 3.0], 2.6);
    let n = carves_exactly_the_rule(320, room, Point3::origin(), 0.4, None);
    assert!(n > 10_000, "{n}");
    // Off centre, at several headings, with holes in the depth. (Not along a grid axis or
    // diagonal through voxel centres: those centres project exactly onto a pixel boundary,
    // where the last bit of rounding picks the pixel.)
    for yaw in [0.05, 0.8, 2.0, -2.6] {
        let at = Point3::new(0.713, 0.0, -1.087);
        assert!(carves_exactly_the_rule(160, room, at, yaw, Some((40, 30))) > 1_000);
    }
}

#[test]
fn full_resolution_carving_is_the_voxel_rule_out_to_range() {
    // 1280² at 120° in a 12 × 12 m room: every wall is beyond the 3 m range.
    let room = ([-6.0, 6.0], [-6.0, 6.0], 3.4);
    let n = carves_exactly_the_rule(1280, room, Point3::origin(), 0.0, None);
    assert!(n > 50_000, "{n}");
}

#[test]
fn box_room_from_its_centre_gives_expected_free_and_explored_counts() {
    // An 8 × 8 m room seen from its centre by the 7-view start sweep plus 2 more views, so the
    // full circle is covered. Explored = the 1.7 m disc (π·1.7² / 0.01 ≈ 908 cells); navigable
    // = every cell whose 0.2–0.3 m voxel is in range: a disc of ≈ 2.6 m (the 0.25 m slice at
    // planar depth < 3 m from a camera 1.5 m up, tilted −30°, with the 0.1 m margin).
    let (cfg, mut m) = fresh(Point3::origin());
    let room = ([-4.0, 4.0], [-4.0, 4.0], 2.6);
    let k = PinholeIntrinsics::from_hfov(256, 256, 120.0).unwrap();
    for i in 0..9 {
        let yaw = (i as f32) * 40f32.to_radians();
        let pose = camera_pose(
            &Point3::origin(),
            yaw,
            1.5,
            cfg.agent.camera_tilt_deg.to_radians(),
        );
        let depth = box_room_depth(&k, &pose, room);
        m.integrate(&depth, &k, &pose).unwrap();
    }
    let occ = m.occupancy(&Point3::origin());
    let explored = occ.explored.iter().filter(|e| **e).count() as f32;
    let disc = std::f32::consts::PI * 1.7f32.powi(2) / 0.01;
    assert!(
        (explored - disc).abs() < 0.03 * disc,
        "explored {explored} vs {disc}"
    );
    // Every explored cell here is on the floor of the room, hence navigable.
    assert!(
        occ.explored
            .iter()
            .zip(&occ.navigable)
            .all(|(e, n)| !*e || *n)
    );
    let nav = occ.island_cells() as f32;
    // Expected radius: for each heading the farthest 0.25 m-high voxel centre with planar
    // depth < 3.0 and in front of the floor; computed per azimuth sample below.
    let expected = expected_nav_disc_cells(&cfg, &k);
    assert!(
        (nav - expected).abs() < 0.06 * expected,
        "navigable {nav} vs {expected}"
    );
    assert_eq!(
        occ.island_cells(),
        occ.navigable.iter().filter(|n| **n).count()
    );
}

/// Navigable cells of an unobstructed floor seen all around, from an independent evaluation
/// of the voxel rule on every cell centre at the occupancy slice (9 views, 40° apart).
fn expected_nav_disc_cells(cfg: &ScopeConfig, k: &PinholeIntrinsics) -> f32 {
    let mut n = 0;
    let tilt = cfg.agent.camera_tilt_deg.to_radians();
    let poses: Vec<Pose> = (0..9)
        .map(|i| camera_pose(&Point3::origin(), i as f32 * 40f32.to_radians(), 1.5, tilt))
        .collect();
    for zi in -40..40 {
        for xi in -40..40 {
            let c = Cell::new(xi, zi);
            let p = c.center(0.1, 0.25);
            let seen = poses.iter().any(|pose| {
                let pc = pose.inverse() * p;
                let Some((pu, pv)) = k.project(&pc.coords) else {
                    return false;
                };
                if pu < 0.0 || pv < 0.0 || pu >= k.width as f32 || pv >= k.height as f32 {
                    return false;
                }
                // Depth of the floor along that pixel's ray.
                let d = pose.rotation * k.ray_dir(pu as u32, pv as u32);
                let t_floor = -1.5 / d.y;
                let z = -pc.z;
                d.y < 0.0 && z < 3.0 && z < t_floor - 0.1
            });
            if seen {
                n += 1;
            }
        }
    }
    n as f32
}

#[test]
fn start_disc_is_free_and_explored() {
    let cfg = ScopeConfig::default();
    let m = FreeSpaceMap::new(&cfg.map, &cfg.agent, &Point3::new(1.0, 0.5, -2.0)).unwrap();
    let occ = m.occupancy(&Point3::new(1.0, 0.5, -2.0));
    let disc = std::f32::consts::PI * 0.36 / 0.01;
    let n = occ.island_cells() as f32;
    assert!((n - disc).abs() < 0.1 * disc, "{n} vs {disc}");
    assert_eq!(occ.explored_island_cells(), occ.island_cells());
}

#[test]
fn map_grows_and_keeps_what_it_knew() {
    let mut cfg = ScopeConfig::default();
    cfg.map.initial_extent_m = 4.0;
    cfg.map.grow_margin_m = 3.0;
    let mut m = FreeSpaceMap::new(&cfg.map, &cfg.agent, &Point3::origin()).unwrap();
    let before = m.free_voxels();
    let w0 = *m.window();
    let k = PinholeIntrinsics::from_hfov(64, 64, 120.0).unwrap();
    let pose = camera_pose(&Point3::new(0.0, 0.0, 0.0), 0.0, 1.5, -0.5);
    let depth = box_room_depth(&k, &pose, ([-5.0, 5.0], [-5.0, 5.0], 2.6));
    m.integrate(&depth, &k, &pose).unwrap();
    assert!(m.window().width > w0.width);
    assert!(m.free_voxels() > before);
    assert!(m.is_explored(Cell::new(0, 0)));
}

#[test]
fn bad_inputs_are_errors() {
    let (_, mut m) = fresh(Point3::origin());
    let k = PinholeIntrinsics::from_hfov(8, 8, 90.0).unwrap();
    let pose = camera_pose(&Point3::origin(), 0.0, 1.5, 0.0);
    assert!(matches!(
        m.integrate(&[1.0; 10], &k, &pose),
        Err(MapError::BufferSize { .. })
    ));
    let high = camera_pose(&Point3::origin(), 0.0, 5.0, 0.0);
    assert!(matches!(
        m.integrate(&[1.0; 64], &k, &high),
        Err(MapError::CameraOutside { .. })
    ));
    // Misses (0, NaN) carve nothing.
    let before = m.free_voxels();
    let mut d = vec![0.0; 64];
    d[3] = f32::NAN;
    m.integrate(&d, &k, &pose).unwrap();
    assert_eq!(m.free_voxels(), before);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    /// Whatever the pose in the room, carving is the brute-force rule.
    #[test]
    fn carving_is_the_voxel_rule_whatever_the_pose(x in -2.5f32..2.5, z in -2.5f32..2.5,
                                                   yaw in -3.1f32..3.1) {
        let room = ([-3.0, 3.0], [-3.0, 3.0], 2.6);
        carves_exactly_the_rule(64, room, Point3::new(x, 0.0, z), yaw, Some((10, 8)));
    }

    /// Whatever the pose, nothing behind the observed surface (the room's walls) is carved,
    /// and the parallel result equals the single-threaded one.
    #[test]
    fn never_carves_beyond_the_walls(x in -1.5f32..1.5, z in -1.5f32..1.5, yaw in -3.1f32..3.1,
                                     tilt in -0.9f32..0.3) {
        let (_, mut m) = fresh(Point3::origin());
        let room = ([-2.0, 2.0], [-2.0, 2.0], 2.6);
        let k = PinholeIntrinsics::from_hfov(160, 160, 120.0).unwrap();
        let pose = camera_pose(&Point3::new(x, 0.0, z), yaw, 1.5, tilt);
        let depth = box_room_depth(&k, &pose, room);
        m.integrate(&depth, &k, &pose).unwrap();
        for i in 0..m.window().len() {
            let c = m.window().cell(i);
            let [cx, cz] = c.center_xz(0.1);
            for l in 0..m.layers() {
                if m.is_free(c, l) {
                    let y = -0.2 + (l as f32 + 0.5) * 0.1;
                    prop_assert!(cx.abs() < 2.0 && cz.abs() < 2.0 && y > 0.0 && y < 2.6,
                        "carved outside the room at ({cx}, {y}, {cz})");
                }
            }
        }
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let (_, mut m1) = fresh(Point3::origin());
        pool.install(|| m1.integrate(&depth, &k, &pose)).unwrap();
        prop_assert_eq!(m1.free_voxels(), m.free_voxels());
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]
    /// A walk of frames and moves through a room larger than the first window (so the map
    /// grows): after every step the occupancy from the kept layers, refreshed over the touched
    /// cells only, equals the occupancy computed afresh from every column.
    #[test]
    fn kept_layers_equal_layers_computed_afresh(
        walk in proptest::collection::vec((-3.5f32..3.5, -3.5f32..3.5, -3.1f32..3.1), 1..6),
    ) {
        let (cfg, mut m) = fresh(Point3::origin());
        let room = ([-4.0, 4.0], [-4.0, 4.0], 2.6);
        let k = PinholeIntrinsics::from_hfov(48, 48, 120.0).unwrap();
        for (x, z, yaw) in walk {
            let agent = Point3::new(x, 0.0, z);
            let pose = camera_pose(&agent, yaw, cfg.agent.camera_height_m, -0.5);
            let depth = box_room_depth(&k, &pose, room);
            m.integrate(&depth, &k, &pose).unwrap();
            let kept = m.occupancy(&agent);
            prop_assert_eq!(&kept, &m.clone().occupancy(&agent));
            m.mark_explored_near(&agent);
            let kept = m.occupancy(&agent);
            prop_assert_eq!(&kept, &m.clone().occupancy(&agent));
        }
    }
}

#[test]
fn an_occupancy_with_nothing_new_recomputes_nothing() {
    let (_, m) = fresh(Point3::origin());
    let a = m.occupancy(&Point3::origin());
    let b = m.occupancy(&Point3::origin());
    assert_eq!(a, b);
    let mut d = m.derived.lock().unwrap();
    let w = *m.window();
    assert_eq!(d.refresh(&w, &m.columns, 1, 2, EXPLORED), 0);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]
    /// The AVX2 carve (where the CPU has it) and the portable one carve the same voxels and
    /// mark the same cells explored, frame after frame of a walk (so later frames meet voxels
    /// already free, and the retest of near columns), with holes (zeros and NaNs) in the depth.
    #[test]
    fn both_builds_carve_the_same_voxels(
        walk in proptest::collection::vec(
            (-2.0f32..2.0, -2.0f32..2.0, -3.1f32..3.1, -0.9f32..0.3), 1..5),
    ) {
        let room = ([-3.0, 3.0], [-3.0, 3.0], 2.6);
        let k = PinholeIntrinsics::from_hfov(96, 96, 120.0).unwrap();
        let (_, mut fast) = fresh(Point3::origin());
        let (_, mut portable) = fresh(Point3::origin());
        for (step, &(x, z, yaw, tilt)) in walk.iter().enumerate() {
            let pose = camera_pose(&Point3::new(x, 0.0, z), yaw, 1.5, tilt);
            let mut depth = box_room_depth(&k, &pose, room);
            for (i, d) in depth.iter_mut().enumerate() {
                if i % 37 == step {
                    *d = 0.0;
                } else if i % 53 == step {
                    *d = f32::NAN;
                }
            }
            let a = fast.integrate(&depth, &k, &pose).unwrap();
            let b = scope_core::isa::Isa::portable_in(|| portable.integrate(&depth, &k, &pose))
                .unwrap();
            prop_assert_eq!(a, b);
            let words = |m: &FreeSpaceMap| -> Vec<u64> {
                m.columns.iter().map(|c| c.load(Relaxed)).collect()
            };
            prop_assert_eq!(words(&fast), words(&portable), "step {}", step);
        }
    }
}
