//! Tests of the HM3D export: folder names, and a generated house exported and read back (both
//! glbs through our importer and the glTF reader, the annotations, the navmesh grid).

#![allow(clippy::unwrap_used)]

use super::*;
use crate::scene::generate::generate;
use std::collections::{BTreeMap, BTreeSet};

#[test]
fn generated_scenes_go_to_val_00900() {
    let id = SceneId("gen-7".into());
    let p = scene_paths(Path::new("/data/hm3d"), &id);
    assert_eq!(
        p.mesh,
        Path::new("/data/hm3d/val/00900-gen-7/gen-7.basis.glb")
    );
    assert_eq!(
        p.navmesh,
        Path::new("/data/hm3d/val/00900-gen-7/gen-7.basis.navmesh")
    );
    assert_eq!(
        p.semantic_txt,
        Path::new("/data/hm3d/val/00900-gen-7/gen-7.semantic.txt")
    );
}

#[test]
fn semantic_colors_are_distinct_and_only_unknown_is_black() {
    assert_eq!(semantic_color(InstanceId(0)), [0, 0, 0]);
    let colors: BTreeSet<[u8; 3]> = (1..20_000).map(|i| semantic_color(InstanceId(i))).collect();
    assert_eq!(colors.len(), 19_999);
    assert!(!colors.contains(&[0, 0, 0]));
    assert_eq!(hex_color([0x2e, 0x05, 0xa4]), "2E05A4");
}

/// Parses `ID.semantic.txt` the way habitat-sim 0.2.5 does (split on `"`, then on `,`).
fn parse_txt(text: &str) -> BTreeMap<u32, ([u8; 3], String, i64)> {
    let mut lines = text.lines();
    assert!(lines.next().unwrap().contains(SEMANTIC_TXT_HEADER));
    let mut out = BTreeMap::new();
    for line in lines.filter(|l| !l.is_empty()) {
        let tokens: Vec<&str> = line.split('"').filter(|t| !t.is_empty()).collect();
        assert_eq!(tokens.len(), 3, "{line}");
        let sub: Vec<&str> = tokens[0].split(',').filter(|t| !t.is_empty()).collect();
        let id: u32 = sub[0].trim().parse().unwrap();
        let c = u32::from_str_radix(sub[1].trim(), 16).unwrap();
        let rgb = [(c >> 16) as u8, (c >> 8) as u8, c as u8];
        let region: i64 = tokens[2]
            .trim_matches(|ch| ch == ' ' || ch == ',')
            .parse()
            .unwrap();
        assert!(
            out.insert(id, (rgb, tokens[1].to_owned(), region))
                .is_none(),
            "{line}"
        );
    }
    out
}

#[test]
fn a_generated_house_round_trips() {
    let cfg = ScopeConfig::default();
    let scene = generate(3, &cfg.scene, &cfg.agent).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let paths = export_hm3d_with_config(&scene, &cfg, dir.path()).unwrap();
    assert_eq!(paths, scene_paths(dir.path(), &scene.scene_id));
    assert!(
        paths
            .dir
            .ends_with(format!("val/00900-{}", scene.scene_id.0))
    );

    // Both meshes: the same triangles and instances as the scene.
    let basis = gltf_io::import_glb(&paths.mesh).unwrap();
    let semantic = gltf_io::import_glb(&paths.semantic_mesh).unwrap();
    assert!(basis.triangle_count() > 1000);
    assert_eq!(basis.triangle_count(), semantic.triangle_count());
    let expected: BTreeSet<u32> = scene
        .objects
        .iter()
        .map(|o| o.instance.0)
        .chain(scene.structure.iter().map(|s| s.instance.0))
        .collect();
    let ids = |s: &gltf_io::ImportedScene| -> BTreeSet<u32> {
        s.instances().keys().map(|i| i.0).collect()
    };
    assert_eq!(ids(&basis), expected);
    assert_eq!(ids(&semantic), expected);
    for id in &expected {
        let a = basis.instance_aabb(InstanceId(*id)).unwrap();
        let b = semantic.instance_aabb(InstanceId(*id)).unwrap();
        assert_eq!(a, b, "instance {id}");
    }

    // The annotations: one line per instance, the category, the room, the colour.
    let txt = parse_txt(&std::fs::read_to_string(&paths.semantic_txt).unwrap());
    assert_eq!(txt.keys().copied().collect::<BTreeSet<_>>(), expected);
    for o in &scene.objects {
        let (rgb, cat, region) = &txt[&o.instance.0];
        assert_eq!(*rgb, semantic_color(o.instance));
        assert_eq!(cat, &o.category);
        assert_eq!(*region, i64::from(o.room.0));
    }
    for s in &scene.structure {
        assert_eq!(txt[&s.instance.0].1, s.kind.category());
    }

    // Every vertex of the semantic mesh has its instance's colour, the one in the txt; the
    // semantic mesh has no materials, the RGB mesh does.
    let (doc, buffers, _) = gltf::import(&paths.semantic_mesh).unwrap();
    assert_eq!(doc.materials().count(), 0);
    let mut vertices = 0usize;
    for node in doc.nodes() {
        let Some(mesh) = node.mesh() else { continue };
        let extras: serde_json::Value =
            serde_json::from_str(node.extras().as_ref().unwrap().get()).unwrap();
        let id = extras["instance"].as_u64().unwrap() as u32;
        for prim in mesh.primitives() {
            assert!(prim.material().index().is_none());
            let reader = prim.reader(|b| Some(&buffers[b.index()]));
            let colors: Vec<[u8; 4]> = reader.read_colors(0).unwrap().into_rgba_u8().collect();
            let n = reader.read_positions().unwrap().count();
            assert_eq!(colors.len(), n);
            for c in colors {
                assert_eq!([c[0], c[1], c[2]], txt[&id].0, "instance {id}");
                assert_eq!(c[3], 255);
            }
            vertices += n;
        }
    }
    assert!(vertices > 1000);
    let (rgb_doc, _, _) = gltf::import(&paths.mesh).unwrap();
    assert!(rgb_doc.materials().count() > 0);

    // The navmesh grid is the world's grid.
    let nav = NavGrid::try_build(&scene, &cfg.agent, &cfg.navigation).unwrap();
    let grid: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&paths.navmesh).unwrap()).unwrap();
    assert_eq!(grid["format"], NAVMESH_FORMAT);
    assert_eq!(grid["cell_m"].as_f64().unwrap() as f32, nav.cell_m());
    let rows = grid["rows"].as_array().unwrap();
    assert_eq!(rows.len(), nav.height());
    let mut free = 0;
    for (j, row) in rows.iter().enumerate() {
        let row = row.as_str().unwrap();
        assert_eq!(row.len(), nav.width());
        for (i, ch) in row.chars().enumerate() {
            assert_eq!(ch == '.', nav.navigable_mask()[j * nav.width() + i]);
            free += usize::from(ch == '.');
        }
    }
    let area = free as f32 * nav.cell_m() * nav.cell_m();
    assert!((area - nav.navigable_area_m2()).abs() < 1e-3 * area.max(1.0));
}
