//! Scene files.

use super::*;

// ---------------------------------------------------------------------------------------------
// Scene files

/// The scene loader on one file and on the same text in memory.
fn check_scene(
    path: &Path,
    bytes: &[u8],
    tally: &Tally,
) -> Result<Option<SceneSpec>, TestCaseError> {
    let origin = path.display().to_string();
    let r = SceneSpec::read(path);
    tally.count("SceneSpec::read", &r);
    if let Err(e) = &r {
        check_scene_error(e, &origin)?;
    }
    if let Ok(text) = std::str::from_utf8(bytes) {
        let m = SceneSpec::from_json(text, "<fuzz scene>");
        prop_assert_eq!(m.is_ok(), r.is_ok(), "file and memory disagree");
        if let Err(e) = &m {
            check_scene_error(e, "<fuzz scene>")?;
        }
    }
    Ok(r.ok())
}

#[test]
fn scene_loader_takes_arbitrary_bytes() {
    let dir = scratch("scene-bytes");
    let path = dir.join("house.json");
    fuzz(
        "scene files/arbitrary bytes",
        10000,
        proptest::collection::vec(any::<u8>(), 0..1024),
        |bytes, tally| {
            write_fresh(&path, &bytes);
            check_scene(&path, &bytes, tally).map(|_| ())
        },
    );
}

#[test]
fn scene_loader_takes_near_miss_houses() {
    let dir = scratch("scene-near-miss");
    let path = dir.join("house.json");
    let base = serde_json::to_value(house()).unwrap();
    let cfg = ScopeConfig::default();
    fuzz(
        "scene files/near-miss houses",
        3000,
        (
            proptest::collection::vec(json_edit(), 1..4),
            proptest::collection::vec(byte_edit(), 0..2),
        ),
        |(edits, byte_edits), tally| {
            let bytes = near_miss_json(&base, &edits, &byte_edits);
            write_fresh(&path, &bytes);
            if let Some(scene) = check_scene(&path, &bytes, tally)? {
                // An accepted scene builds a world, or the world says why not.
                let id = scene.scene_id.to_string();
                let w = SimWorld::new(scene, &cfg);
                tally.count("SimWorld::new", &w);
                if let Err(e) = w {
                    let shown = e.to_string();
                    prop_assert!(shown.contains(&id), "{shown:?} does not name scene {id}");
                }
            }
            Ok(())
        },
    );
}

/// Regression: a scene file with one object 1e30 m wide was accepted, and building its world
/// took 212 s (1e6 m: 2 s), because an object's parts grow with its size (a kitchen counter's
/// doors, a radiator's fins). Objects must now lie inside the house, whose bounds are at most
/// `MAX_SCENE_EXTENT_M` wide.
#[test]
fn regression_a_huge_object_made_building_the_world_take_minutes() {
    let base = serde_json::to_value(house()).unwrap();
    for size in [1e30, 1e6, 1e3] {
        let mut v = base.clone();
        v["objects"][0]["size"][0] = Value::from(size);
        let e = SceneSpec::from_json(&v.to_string(), "huge.json").unwrap_err();
        let shown = e.to_string();
        assert!(
            matches!(&e, SceneError::Invalid { field, .. } if field == "objects[0]"),
            "{shown}"
        );
        assert!(
            shown.starts_with("huge.json: objects[0]: ") && shown.contains("outside the house"),
            "{shown}"
        );
    }
    // A house as wide as the limit allows still builds its world, and its 800 m object adds
    // parts at most linearly with its width (the count, not the time, is what grew; counted, as
    // a time limit would be noise on a shared machine).
    let mut v = base.clone();
    v["bounds"]["max"][0] = Value::from(900.0);
    v["objects"][0]["size"][0] = Value::from(800.0);
    v["objects"][0]["center"][0] = Value::from(450.0);
    v["objects"][0]["yaw_rad"] = Value::from(0.0);
    let scene = SceneSpec::from_json(&v.to_string(), "wide.json").unwrap();
    let base_parts = SimWorld::new(
        SceneSpec::from_json(&base.to_string(), "base.json").unwrap(),
        &ScopeConfig::default(),
    )
    .map(|w| w.renderer().world().len());
    let wide_parts =
        SimWorld::new(scene, &ScopeConfig::default()).map(|w| w.renderer().world().len());
    let (base_parts, wide_parts) = (base_parts.unwrap(), wide_parts.unwrap());
    assert!(
        wide_parts - base_parts <= 2 * 800,
        "an 800 m object made {} parts (base house {base_parts})",
        wide_parts - base_parts
    );
}

/// Regression: a scene file with an infinite (1e39 read as f32) or negative wall height, floor
/// height, bounds or door width was accepted; each is now refused naming the field.
#[test]
fn regression_non_finite_house_dimensions_were_accepted() {
    let base = serde_json::to_value(house()).unwrap();
    let cases: &[(&str, f64, &str)] = &[
        ("/wall_height_m", 1e39, "wall_height_m"),
        ("/wall_height_m", -1.0, "wall_height_m"),
        ("/wall_height_m", 0.0, "wall_height_m"),
        ("/floor_y", -1e39, "floor_y"),
        ("/bounds/min/0", -1e39, "bounds"),
        ("/bounds/max/1", 1e6, "bounds"),
        ("/rooms/0/rect/max/0", 1e6, "rooms[0].rect"),
        ("/doors/0/width_m", -1.0, "doors[0].width_m"),
        ("/doors/0/width_m", 1e39, "doors[0].width_m"),
        ("/doors/0/center/1", 1e39, "doors[0].center"),
    ];
    for (pointer, value, field) in cases {
        let mut v = base.clone();
        *v.pointer_mut(pointer).unwrap() = Value::from(*value);
        let e = SceneSpec::from_json(&v.to_string(), "odd.json").unwrap_err();
        let shown = e.to_string();
        // A value past f32's range may already be refused by the JSON reader (whether it is
        // depends on serde_json's features in the build: `cargo test --workspace` enables more
        // than `-p scope-sim`); either way the error names the file and the field.
        if value.abs() > f64::from(f32::MAX) && !matches!(&e, SceneError::Invalid { .. }) {
            let leaf = field.split(['.', '[']).next().unwrap_or(field);
            assert!(
                shown.starts_with("odd.json: ") && shown.contains(leaf),
                "{pointer} = {value}: {shown}"
            );
            continue;
        }
        assert!(
            matches!(&e, SceneError::Invalid { field: f, .. } if f == field),
            "{pointer} = {value}: {shown}"
        );
        assert!(
            shown.starts_with(&format!("odd.json: {field}: ")),
            "{shown}"
        );
    }
}
