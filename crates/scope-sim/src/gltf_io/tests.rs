//! Tests of the glTF export and import: structure of the exported file, export → import round
//! trips, hand-made files with hierarchies and bad data (the Khronos validator's test is in
//! `validator_tests.rs`).

use super::export::parts_to_glb_bytes;
use super::import::category_from_name;
use super::mesh::srgb_to_linear;
use super::*;
use crate::scene::{
    Color, Material, ObjectSpec, Rect, RoomSpec, RoomType, SCENE_FORMAT_VERSION, SceneSpec,
    StructureKind, StructureSpec,
};
use crate::shapes::{Part, Primitive, scene_parts};
use proptest::prelude::*;
use scope_core::ids::{InstanceId, RoomId, SceneId};
use std::collections::{BTreeMap, BTreeSet, HashMap};

fn color(name: &str, rgb: [u8; 3]) -> Color {
    Color {
        name: name.into(),
        rgb,
    }
}

fn structure(
    id: u32,
    kind: StructureKind,
    min: [f32; 3],
    max: [f32; 3],
    rgb: [u8; 3],
) -> StructureSpec {
    StructureSpec {
        instance: InstanceId(id),
        kind,
        room: Some(RoomId(0)),
        min,
        max,
        color: color("white", rgb),
        material: Material::Plaster,
    }
}

fn object(id: u32, category: &str, center: [f32; 3], size: [f32; 3], c: Color) -> ObjectSpec {
    ObjectSpec {
        instance: InstanceId(id),
        category: category.into(),
        room: RoomId(0),
        center,
        size,
        yaw_rad: 0.0,
        color: c,
        material: Material::Wood,
        support: None,
        state: None,
    }
}

/// One 4 m × 3 m bedroom: floor, ceiling, two walls, a bed, two chairs of the same colour, a
/// lamp and a vase (cylinders).
pub(super) fn small_scene() -> SceneSpec {
    let brown = color("dark brown", [92, 64, 51]);
    let mut objects = vec![
        object(10, "bed", [1.0, 0.3, 1.0], [1.6, 0.6, 2.0], brown.clone()),
        object(
            11,
            "chair",
            [3.0, 0.45, 0.5],
            [0.5, 0.9, 0.5],
            brown.clone(),
        ),
        object(12, "chair", [3.0, 0.45, 1.5], [0.5, 0.9, 0.5], brown),
        object(
            13,
            "lamp",
            [3.5, 0.75, 2.5],
            [0.4, 1.5, 0.4],
            color("white", [240, 240, 235]),
        ),
        object(
            14,
            "vase",
            [2.0, 0.15, 2.6],
            [0.2, 0.3, 0.2],
            color("blue", [40, 70, 160]),
        ),
    ];
    objects[3].yaw_rad = std::f32::consts::FRAC_PI_2;
    SceneSpec {
        format_version: SCENE_FORMAT_VERSION,
        scene_id: SceneId("test-room".into()),
        seed: 7,
        floor_y: 0.0,
        wall_height_m: 2.5,
        bounds: Rect {
            min: [0.0, 0.0],
            max: [4.0, 3.0],
        },
        rooms: vec![RoomSpec {
            id: RoomId(0),
            room_type: RoomType::Bedroom,
            rect: Rect {
                min: [0.0, 0.0],
                max: [4.0, 3.0],
            },
        }],
        doors: vec![],
        structure: vec![
            structure(
                1,
                StructureKind::Floor,
                [0.0, -0.05, 0.0],
                [4.0, 0.0, 3.0],
                [180, 150, 110],
            ),
            structure(
                2,
                StructureKind::Ceiling,
                [0.0, 2.5, 0.0],
                [4.0, 2.55, 3.0],
                [245, 245, 245],
            ),
            structure(
                3,
                StructureKind::Wall,
                [-0.05, 0.0, 0.0],
                [0.05, 2.5, 3.0],
                [230, 225, 215],
            ),
            structure(
                4,
                StructureKind::Wall,
                [0.0, 0.0, -0.05],
                [4.0, 2.5, 0.05],
                [230, 225, 215],
            ),
        ],
        objects,
    }
}

/// The union of the parts' bounding boxes per instance.
fn part_bounds(parts: &[Part]) -> BTreeMap<InstanceId, ([f32; 3], [f32; 3])> {
    let mut out: BTreeMap<InstanceId, ([f32; 3], [f32; 3])> = BTreeMap::new();
    for p in parts {
        let (lo, hi) = p.primitive.aabb();
        let e = out.entry(p.instance).or_insert((lo, hi));
        for k in 0..3 {
            e.0[k] = e.0[k].min(lo[k]);
            e.1[k] = e.1[k].max(hi[k]);
        }
    }
    out
}

/// Reads `count` little-endian f32 triples of accessor `acc` straight from the BIN chunk.
fn read_vec3(doc: &gltf::Document, bin: &[u8], acc: &gltf::Accessor) -> Vec<[f32; 3]> {
    let view = acc.view().unwrap();
    assert_eq!(view.buffer().index(), 0);
    let _ = doc;
    let stride = view.stride().unwrap_or(12);
    (0..acc.count())
        .map(|i| {
            let at = view.offset() + acc.offset() + i * stride;
            [0, 1, 2]
                .map(|k| f32::from_le_bytes(bin[at + 4 * k..at + 4 * k + 4].try_into().unwrap()))
        })
        .collect()
}

fn extras_of(node: &gltf::Node) -> serde_json::Value {
    serde_json::from_str(node.extras().as_ref().expect("extras").get()).unwrap()
}

#[test]
fn export_is_structurally_sound() {
    let scene = small_scene();
    let bytes = to_glb_bytes(&scene).unwrap();
    assert_eq!(&bytes[..4], b"glTF");
    assert_eq!(bytes.len() % 4, 0);
    assert_eq!(
        u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize,
        bytes.len()
    );
    let gltf::Gltf { document, blob } = gltf::Gltf::from_slice(&bytes).unwrap();
    let bin = blob.expect("BIN chunk");
    assert_eq!(document.buffers().count(), 1);
    assert!(bin.len() >= document.buffers().next().unwrap().length());

    // Buffer views: aligned, targeted, inside the buffer.
    for v in document.views() {
        assert!(v.target().is_some(), "view {} has no target", v.index());
        assert_eq!(v.offset() % 4, 0);
        assert!(v.offset() + v.length() <= bin.len());
    }

    let parts = scene_parts(&scene);
    let owners: BTreeSet<InstanceId> = parts.iter().map(|p| p.instance).collect();
    let mesh_nodes: Vec<gltf::Node> = document.nodes().filter(|n| n.mesh().is_some()).collect();
    assert_eq!(mesh_nodes.len(), owners.len());

    // One material per distinct colour, linear base colour.
    let colours: BTreeSet<[u8; 3]> = parts.iter().map(|p| p.rgb).collect();
    assert_eq!(document.materials().count(), colours.len());

    let mut seen = BTreeSet::new();
    for node in &mesh_nodes {
        let extras = extras_of(node);
        let id = InstanceId(extras["instance"].as_u64().unwrap() as u32);
        assert!(seen.insert(id), "instance {id} exported twice");
        let category = scene.category_of(id).unwrap();
        assert_eq!(extras["category"], category);
        assert_eq!(node.name().unwrap(), format!("{category}_{id}"));
        assert_eq!(extras["room"], 0);
        assert!(extras["material"].is_string());
        assert!(extras["color"].is_string());
        let t = match node.transform() {
            gltf::scene::Transform::Decomposed { translation, .. } => translation,
            gltf::scene::Transform::Matrix { .. } => panic!("expected a translation"),
        };
        let my_colours: BTreeSet<[u8; 3]> = parts
            .iter()
            .filter(|p| p.instance == id)
            .map(|p| p.rgb)
            .collect();
        let mesh = node.mesh().unwrap();
        assert_eq!(mesh.primitives().count(), my_colours.len());
        for prim in mesh.primitives() {
            assert_eq!(prim.mode(), gltf::mesh::Mode::Triangles);
            let pos = prim.get(&gltf::Semantic::Positions).unwrap();
            let verts = read_vec3(&document, &bin, &pos);
            let min: Vec<f32> = serde_json::from_value(pos.min().unwrap()).unwrap();
            let max: Vec<f32> = serde_json::from_value(pos.max().unwrap()).unwrap();
            for k in 0..3 {
                // Exact bounds: the validator compares them with the data bit for bit.
                let lo = verts.iter().map(|v| v[k]).fold(f32::INFINITY, f32::min);
                let hi = verts.iter().map(|v| v[k]).fold(f32::NEG_INFINITY, f32::max);
                assert_eq!(min[k], lo);
                assert_eq!(max[k], hi);
            }
            let normals = read_vec3(
                &document,
                &bin,
                &prim.get(&gltf::Semantic::Normals).unwrap(),
            );
            assert_eq!(normals.len(), verts.len());
            for n in &normals {
                let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                assert!((len - 1.0).abs() < 1e-5);
            }
            let idx = prim.indices().unwrap();
            assert_eq!(idx.data_type(), gltf::accessor::DataType::U32);
            assert_eq!(idx.count() % 3, 0);
            let rgba = prim.material().pbr_metallic_roughness().base_color_factor();
            let rgb = [0, 1, 2].map(|k| {
                let want = my_colours
                    .iter()
                    .map(|c| srgb_to_linear(c[k]))
                    .any(|l| l == rgba[k]);
                assert!(want, "base colour {rgba:?} is not a linearised part colour");
                rgba[k]
            });
            assert_eq!(rgba[3], 1.0);
            let _ = rgb;
            // World positions lie inside the instance's part bounds.
            let (lo, hi) = part_bounds(&parts)[&id];
            for v in &verts {
                for k in 0..3 {
                    let w = v[k] + t[k];
                    assert!(w >= lo[k] - 1e-4 && w <= hi[k] + 1e-4);
                }
            }
        }
    }

    // The root node groups every mesh node; the scene has only the root.
    let scene0 = document.default_scene().unwrap();
    let roots: Vec<gltf::Node> = scene0.nodes().collect();
    assert_eq!(roots.len(), 1);
    assert_eq!(roots[0].name(), Some("test-room"));
    assert_eq!(roots[0].children().count(), owners.len());
}

#[test]
fn round_trip_keeps_instances_bounds_and_colours() {
    let scene = small_scene();
    let parts = scene_parts(&scene);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("house.glb");
    export_glb(&scene, &path).unwrap();
    let imported = import_glb(&path).unwrap();
    assert_eq!(imported.source, path.display().to_string());

    let want: BTreeMap<InstanceId, &str> = parts
        .iter()
        .map(|p| (p.instance, scene.category_of(p.instance).unwrap()))
        .collect();
    assert_eq!(imported.instances(), want);

    for (id, (lo, hi)) in part_bounds(&parts) {
        let (ilo, ihi) = imported.instance_aabb(id).unwrap();
        for k in 0..3 {
            assert!((ilo[k] - lo[k]).abs() < 1e-4, "{id} min {ilo:?} vs {lo:?}");
            assert!((ihi[k] - hi[k]).abs() < 1e-4, "{id} max {ihi:?} vs {hi:?}");
        }
    }
    // Colours survive sRGB → linear → sRGB exactly; metadata survives.
    let part_colours: BTreeSet<(InstanceId, [u8; 3])> =
        parts.iter().map(|p| (p.instance, p.rgb)).collect();
    let got_colours: BTreeSet<(InstanceId, [u8; 3])> = imported
        .meshes
        .iter()
        .map(|m| (m.instance, m.rgb))
        .collect();
    assert_eq!(got_colours, part_colours);
    let part_surfaces: BTreeSet<(InstanceId, [u8; 3], String)> = parts
        .iter()
        .map(|p| (p.instance, p.rgb, format!("{:?}", p.material)))
        .collect();
    let got_surfaces: BTreeSet<(InstanceId, [u8; 3], String)> = imported
        .meshes
        .iter()
        .map(|m| (m.instance, m.rgb, format!("{:?}", m.material)))
        .collect();
    assert_eq!(got_surfaces, part_surfaces);
    assert_eq!(imported.meshes.len(), part_surfaces.len());
    for m in &imported.meshes {
        assert_eq!(m.room, Some(RoomId(0)));
        assert_eq!(m.name, format!("{}_{}", m.category, m.instance));
    }
    // Triangle count: 12 per box, 4 × segments per cylinder.
    let expected_tris: usize = parts
        .iter()
        .map(|p| match p.primitive {
            Primitive::Box { .. } => 12,
            Primitive::Cylinder { .. } => 4 * mesh::CYLINDER_SEGMENTS as usize,
        })
        .sum();
    assert_eq!(imported.triangle_count(), expected_tris);
}

#[test]
fn imported_world_hits_the_known_wall_at_the_expected_distance() {
    let scene = small_scene();
    let bytes = to_glb_bytes(&scene).unwrap();
    let world = import_slice(&bytes, None, "<memory>")
        .unwrap()
        .into_ray_world()
        .unwrap();
    // Wall 3 spans x ∈ [-0.05, 0.05]; at y = 1.2 nothing stands between it and x = 2.
    let hit = world
        .cast([2.0, 1.2, 1.5], [-1.0, 0.0, 0.0], 100.0)
        .unwrap();
    assert_eq!(hit.instance, InstanceId(3));
    assert!((hit.toi - 1.95).abs() < 1e-4, "toi {}", hit.toi);
    assert_eq!(hit.rgb, [230, 225, 215]);
    assert_eq!(hit.material, Material::Plaster);
    // Straight down onto the floor slab (top at y = 0).
    let hit = world
        .cast([2.0, 1.2, 1.5], [0.0, -1.0, 0.0], 100.0)
        .unwrap();
    assert_eq!(hit.instance, InstanceId(1));
    assert!((hit.toi - 1.2).abs() < 1e-4, "toi {}", hit.toi);
}

#[test]
fn imported_world_sees_what_the_procedural_world_sees() {
    let scene = small_scene();
    let procedural = crate::raycast::RayWorld::from_scene(&scene);
    let imported = import_slice(&to_glb_bytes(&scene).unwrap(), None, "<memory>")
        .unwrap()
        .into_ray_world()
        .unwrap();
    let origin = [2.2, 1.5, 2.7];
    let (mut same, mut total) = (0, 0);
    for i in 0..40 {
        for j in 0..30 {
            let yaw = std::f32::consts::PI * (0.05 + 0.9 * i as f32 / 39.0);
            let pitch = -1.4 + 1.3 * j as f32 / 29.0;
            let dir = [
                yaw.cos() * pitch.cos(),
                pitch.sin(),
                -yaw.sin() * pitch.cos(),
            ];
            let (a, b) = (
                procedural.cast(origin, dir, 50.0),
                imported.cast(origin, dir, 50.0),
            );
            total += 1;
            match (a, b) {
                (Some(a), Some(b)) if a.instance == b.instance => {
                    same += 1;
                    // Cylinders are 16-gons in the file: their surface sags by ≤ 2 % of a
                    // radius, more along an oblique ray.
                    assert!((a.toi - b.toi).abs() < 0.05, "{dir:?}: {a:?} vs {b:?}");
                    if (a.toi - b.toi).abs() < 1e-4 {
                        assert_eq!((a.rgb, a.material), (b.rgb, b.material), "{dir:?}");
                    }
                }
                (None, None) => same += 1,
                _ => {}
            }
        }
    }
    assert!(same * 100 >= total * 98, "{same} of {total} rays agree");
}

#[test]
fn generated_house_round_trips() {
    let scene = crate::scene::generate::generate(
        11,
        &scope_core::config::SceneConfig::default(),
        &scope_core::config::AgentConfig::default(),
    )
    .unwrap();
    let parts = scene_parts(&scene);
    let bytes = to_glb_bytes(&scene).unwrap();
    let imported = import_slice(&bytes, None, "<memory>").unwrap();
    let want = part_bounds(&parts);
    assert_eq!(imported.instances().len(), want.len());
    for (id, (lo, hi)) in &want {
        assert_eq!(
            imported.instances()[id],
            scene.category_of(*id).unwrap(),
            "{id}"
        );
        let (ilo, ihi) = imported.instance_aabb(*id).unwrap();
        for k in 0..3 {
            assert!((ilo[k] - lo[k]).abs() < 1e-4 && (ihi[k] - hi[k]).abs() < 1e-4);
        }
    }
    eprintln!(
        "{}: {} parts, {} instances, {} meshes, {} triangles, {} bytes",
        scene.scene_id,
        parts.len(),
        want.len(),
        imported.meshes.len(),
        imported.triangle_count(),
        bytes.len()
    );
    let meshes = imported.meshes.len();
    let world = imported.into_ray_world().unwrap();
    assert_eq!(world.len(), meshes);
    // Looking down from 1.2 m above a room centre meets the floor or something standing on it.
    let c = scene.rooms[0].rect.center();
    let hit = world
        .cast([c[0], 1.2, c[1]], [0.0, -1.0, 0.0], 10.0)
        .unwrap();
    let expected = crate::raycast::RayWorld::from_scene(&scene)
        .cast([c[0], 1.2, c[1]], [0.0, -1.0, 0.0], 10.0)
        .unwrap();
    assert_eq!(hit.instance, expected.instance);
    assert!((hit.toi - expected.toi).abs() < 0.05);
}

#[test]
fn export_to_a_missing_directory_names_the_path() {
    let err = export_glb(
        &small_scene(),
        std::path::Path::new("/nonexistent/dir/x.glb"),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("/nonexistent/dir/x.glb"), "{err}");
    let err = import_glb(std::path::Path::new("/nonexistent/y.glb"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("/nonexistent/y.glb"), "{err}");
}

#[test]
fn scene_without_structure_or_objects_exports_a_valid_empty_file() {
    let mut scene = small_scene();
    scene.structure.clear();
    scene.objects.clear();
    let bytes = to_glb_bytes(&scene).unwrap();
    let g = gltf::Gltf::from_slice(&bytes).unwrap();
    assert_eq!(g.document.meshes().count(), 0);
    assert_eq!(g.document.buffers().count(), 0);
    let imported = import_slice(&bytes, None, "<memory>").unwrap();
    assert!(imported.meshes.is_empty());
}

#[test]
fn explicit_cylinder_parts_round_trip() {
    let scene = small_scene();
    let parts = vec![
        Part {
            primitive: Primitive::Cylinder {
                center: [1.0, 0.5, -2.0],
                half_height: 0.5,
                radius: 0.25,
            },
            instance: InstanceId(13),
            rgb: [1, 2, 3],
            material: Material::Metal,
        },
        Part {
            primitive: Primitive::Box {
                center: [1.0, 1.1, -2.0],
                half_extents: [0.3, 0.1, 0.3],
            },
            instance: InstanceId(13),
            rgb: [250, 250, 250],
            material: Material::Fabric,
        },
    ];
    let bytes = parts_to_glb_bytes(&scene, &parts).unwrap();
    let imported = import_slice(&bytes, None, "<memory>").unwrap();
    assert_eq!(imported.meshes.len(), 2);
    let (lo, hi) = imported.instance_aabb(InstanceId(13)).unwrap();
    let want = ([0.7, 0.0, -2.3], [1.3, 1.2, -1.7]);
    for k in 0..3 {
        assert!((lo[k] - want.0[k]).abs() < 1e-5, "{lo:?}");
        assert!((hi[k] - want.1[k]).abs() < 1e-5, "{hi:?}");
    }
    assert_eq!(imported.meshes[0].category, "lamp");
}

#[test]
fn category_from_node_names() {
    assert_eq!(category_from_name("chair_12").as_deref(), Some("chair"));
    assert_eq!(
        category_from_name("kitchen_counter_7").as_deref(),
        Some("kitchen_counter")
    );
    assert_eq!(
        category_from_name("Kitchen Counter.003").as_deref(),
        Some("kitchen_counter")
    );
    assert_eq!(category_from_name("tv").as_deref(), Some("tv"));
    assert_eq!(category_from_name("sofa_2_1").as_deref(), Some("sofa"));
    assert_eq!(category_from_name("12"), None);
    assert_eq!(category_from_name(""), None);
    assert_eq!(category_from_name("_5"), None);
}

// ---- hand-made files -------------------------------------------------------------------------

/// Packs a JSON document and a BIN chunk into GLB bytes.
fn glb(doc: &serde_json::Value, bin: Vec<u8>) -> Vec<u8> {
    gltf::binary::Glb {
        header: gltf::binary::Header {
            magic: *b"glTF",
            version: 2,
            length: 0,
        },
        json: serde_json::to_vec(doc).unwrap().into(),
        bin: Some(bin.into()),
    }
    .to_vec()
    .unwrap()
}

/// One triangle `(0,0,0) (1,0,0) (0,1,0)` as positions + u16 indices (padded) in a buffer,
/// and the accessor/view JSON that reads it. `index_values` replaces the indices.
fn triangle_file(nodes: serde_json::Value, scene_nodes: &[u32], index_values: [u16; 3]) -> Vec<u8> {
    let mut bin = Vec::new();
    for v in [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
        for c in v {
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    for i in index_values {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    bin.extend_from_slice(&[0, 0]);
    let doc = serde_json::json!({
        "asset": {"version": "2.0"},
        "buffers": [{"byteLength": bin.len()}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 36, "target": 34962},
            {"buffer": 0, "byteOffset": 36, "byteLength": 6, "target": 34963}
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
             "min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 0.0]},
            {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}
        ],
        "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [0.2158605, 0.0, 1.0, 1.0]}}],
        "meshes": [
            {"name": "tri", "primitives": [{"attributes": {"POSITION": 0}, "indices": 1, "material": 0}]},
            {"primitives": [{"attributes": {"POSITION": 0}, "mode": 1}]}
        ],
        "nodes": nodes,
        "scenes": [{"nodes": scene_nodes}],
        "scene": 0
    });
    glb(&doc, bin)
}

#[test]
fn import_applies_transforms_down_the_hierarchy_and_names_categories() {
    // node 0: translate (1,2,3), scale 2; child node 1: 90° about +y, mesh "chair_7" (no extras);
    // node 2: a LINES mesh (skipped); node 3: root with extras and a mirroring scale.
    let s = std::f32::consts::FRAC_1_SQRT_2;
    let nodes = serde_json::json!([
        {"name": "group", "translation": [1.0, 2.0, 3.0], "scale": [2.0, 2.0, 2.0], "children": [1, 2]},
        {"name": "chair_7", "rotation": [0.0, s, 0.0, s], "mesh": 0},
        {"name": "wire_1", "mesh": 1},
        {"name": "whatever", "mesh": 0, "scale": [-1.0, 1.0, 1.0],
         "extras": {"instance": 40, "category": "sofa", "room": 3, "material": "leather"}}
    ]);
    let bytes = triangle_file(nodes, &[0, 3], [0, 1, 2]);
    let imported = import_slice(&bytes, None, "hand.glb").unwrap();
    assert_eq!(imported.meshes.len(), 2, "the LINES primitive is skipped");

    let chair = &imported.meshes[0];
    assert_eq!(chair.category, "chair");
    assert_eq!(chair.name, "chair_7");
    assert_eq!(
        chair.instance,
        InstanceId(41),
        "assigned above the explicit 40"
    );
    assert_eq!(chair.material, Material::Plastic);
    assert_eq!(chair.room, None);
    assert_eq!(chair.rgb, [128, 0, 255]);
    // Rotation by +90° about y maps x → −z; then scale 2 and translate.
    let want = [[1.0, 2.0, 3.0], [1.0, 2.0, 1.0], [1.0, 4.0, 3.0]];
    for (v, w) in chair.vertices.iter().zip(want) {
        for k in 0..3 {
            assert!((v[k] - w[k]).abs() < 1e-5, "{:?} vs {w:?}", chair.vertices);
        }
    }
    assert_eq!(chair.indices, vec![[0, 1, 2]]);

    let sofa = &imported.meshes[1];
    assert_eq!(
        (
            sofa.category.as_str(),
            sofa.instance,
            sofa.room,
            sofa.material
        ),
        ("sofa", InstanceId(40), Some(RoomId(3)), Material::Leather)
    );
    assert_eq!(sofa.vertices[1], [-1.0, 0.0, 0.0]);
    assert_eq!(
        sofa.indices,
        vec![[0, 2, 1]],
        "a mirroring transform flips the winding"
    );
}

#[test]
fn import_survives_a_node_cycle() {
    let nodes = serde_json::json!([
        {"name": "a_1", "mesh": 0, "children": [1]},
        {"name": "b_2", "mesh": 0, "children": [0]}
    ]);
    let bytes = triangle_file(nodes, &[0], [0, 1, 2]);
    // gltf's validation lets the cycle through; the importer reads each node once.
    let imported = import_slice(&bytes, None, "cycle.glb").unwrap();
    assert_eq!(imported.meshes.len(), 2);
}

#[test]
fn bad_files_are_errors_that_name_the_source() {
    let nodes = serde_json::json!([{"name": "chair_1", "mesh": 0}]);
    let err = import_slice(
        &triangle_file(nodes, &[0], [0, 1, 7]),
        None,
        "bad-index.glb",
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("bad-index.glb") && err.contains("index 7"),
        "{err}"
    );

    let err = import_slice(b"not a gltf file", None, "junk.glb")
        .unwrap_err()
        .to_string();
    assert!(err.contains("junk.glb"), "{err}");

    // A view that claims more bytes than the buffer holds.
    let nodes = serde_json::json!([{"name": "chair_1", "mesh": 0}]);
    let mut bytes = triangle_file(nodes, &[0], [0, 1, 2]);
    let good = import_slice(&bytes, None, "<memory>");
    assert!(good.is_ok());
    let n = bytes.len();
    bytes.truncate(n - 8);
    assert!(import_slice(&bytes, None, "short.glb").is_err());
}

#[test]
fn external_buffers_need_a_base_directory() {
    let doc = serde_json::json!({
        "asset": {"version": "2.0"},
        "buffers": [{"byteLength": 4, "uri": "missing.bin"}],
    });
    let bytes = serde_json::to_vec(&doc).unwrap();
    let err = import_slice(&bytes, None, "ext.gltf")
        .unwrap_err()
        .to_string();
    assert!(err.contains("ext.gltf"), "{err}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// Corrupting bytes of a valid file never panics: the import returns meshes or an error.
    #[test]
    fn corrupted_files_never_panic(
        flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..12),
        cut in prop::option::of(any::<prop::sample::Index>()),
    ) {
        let nodes = serde_json::json!([
            {"name": "group", "translation": [1.0, 2.0, 3.0], "children": [1]},
            {"name": "chair_7", "mesh": 0, "extras": {"instance": 3}}
        ]);
        let mut bytes = triangle_file(nodes, &[0], [0, 1, 2]);
        for (at, value) in flips {
            let i = at.index(bytes.len());
            bytes[i] = value;
        }
        if let Some(cut) = cut {
            let keep = cut.index(bytes.len());
            bytes.truncate(keep);
        }
        let _ = import_slice(&bytes, None, "fuzz.glb");
    }

    /// Any scene of random boxes round-trips its instances and bounds.
    #[test]
    fn random_box_scenes_round_trip(
        boxes in prop::collection::vec(
            (prop::array::uniform3(-10.0f32..10.0), prop::array::uniform3(0.01f32..2.0), 0u32..4, any::<[u8; 3]>()),
            1..12,
        ),
    ) {
        let scene = small_scene();
        let parts: Vec<Part> = boxes
            .iter()
            .map(|&(center, half_extents, owner, rgb)| Part {
                primitive: Primitive::Box { center, half_extents },
                instance: InstanceId(10 + owner),
                rgb,
                material: Material::Wood,
            })
            .collect();
        let bytes = parts_to_glb_bytes(&scene, &parts).unwrap();
        let imported = import_slice(&bytes, None, "<memory>").unwrap();
        let want = part_bounds(&parts);
        prop_assert_eq!(
            imported.instances().keys().copied().collect::<Vec<_>>(),
            want.keys().copied().collect::<Vec<_>>()
        );
        for (id, (lo, hi)) in want {
            let (ilo, ihi) = imported.instance_aabb(id).unwrap();
            for k in 0..3 {
                prop_assert!((ilo[k] - lo[k]).abs() < 1e-4 && (ihi[k] - hi[k]).abs() < 1e-4);
            }
        }
        let colours: HashMap<InstanceId, BTreeSet<[u8; 3]>> =
            parts.iter().fold(HashMap::new(), |mut m, p| {
                m.entry(p.instance).or_default().insert(p.rgb);
                m
            });
        for m in &imported.meshes {
            prop_assert!(colours[&m.instance].contains(&m.rgb));
        }
    }
}
