//! Writing a [`SceneSpec`] as binary glTF.
//!
//! Layout of the file: one buffer (the GLB `BIN` chunk) split into three buffer views — all
//! positions, all normals (both `ARRAY_BUFFER`, stride 12) and all indices
//! (`ELEMENT_ARRAY_BUFFER`) — with one accessor per primitive attribute pointing into them. Each
//! instance is a node translated to the centre of its bounding box, its vertices relative to
//! it; POSITION accessors carry the exact component-wise min/max of their data, as the Khronos
//! validator requires. Everything is 4-byte aligned because every component is an `f32` or `u32`.

use super::GltfError;
use super::mesh::{CYLINDER_SEGMENTS, TriMesh, srgb_to_linear};
use crate::scene::{Material, SceneSpec};
use crate::shapes::{Part, Primitive};
use gltf_json as json;
use json::validation::{Checked::Valid, USize64};
use scope_core::ids::{InstanceId, RoomId};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// The `asset.generator` string written into every file.
const GENERATOR: &str = concat!("SCOPE-rs scope-sim ", env!("CARGO_PKG_VERSION"));

/// Metallic factor of every exported material (the albedos are dielectric paints and woods).
const METALLIC: f32 = 0.0;
/// Roughness factor of every exported material (matte, like the renderer's Lambert shading).
const ROUGHNESS: f32 = 0.9;

/// What a node says about its instance (written as its `extras`).
#[derive(Clone, Debug, PartialEq)]
struct NodeMeta {
    category: String,
    room: Option<RoomId>,
    material: Material,
    color: String,
    /// The sRGB albedo `color` names.
    rgb: [u8; 3],
}

/// The metadata of an instance of the scene, `None` for an id the scene does not know.
fn meta_of(scene: &SceneSpec, id: InstanceId) -> Option<NodeMeta> {
    if let Some(o) = scene.object(id) {
        return Some(NodeMeta {
            category: o.category.clone(),
            room: Some(o.room),
            material: o.material,
            color: o.color.name.clone(),
            rgb: o.color.rgb,
        });
    }
    scene
        .structure
        .iter()
        .find(|s| s.instance == id)
        .map(|s| NodeMeta {
            category: s.kind.category().to_owned(),
            room: s.room,
            material: s.material,
            color: s.color.name.clone(),
            rgb: s.color.rgb,
        })
}

/// Writes `scene` as a binary glTF file at `path`.
///
/// # Errors
/// [`GltfError::Io`] naming `path` when it cannot be written; [`GltfError::Encode`] on an
/// (unexpected) serialisation failure.
pub fn export_glb(scene: &SceneSpec, path: &Path) -> Result<(), GltfError> {
    let bytes = to_glb_bytes(scene)?;
    std::fs::write(path, bytes).map_err(|source| GltfError::Io {
        path: path.display().to_string(),
        source,
    })?;
    tracing::info!(path = %path.display(), scene = %scene.scene_id, "wrote glTF");
    Ok(())
}

/// Encodes `scene` as the bytes of a binary glTF (`.glb`) file.
///
/// # Errors
/// [`GltfError::Encode`] on an (unexpected) serialisation failure.
pub fn to_glb_bytes(scene: &SceneSpec) -> Result<Vec<u8>, GltfError> {
    parts_to_glb_bytes(scene, &crate::shapes::scene_parts(scene))
}

/// Encodes `parts` as a binary glTF, taking node names and metadata from `scene`.
pub(super) fn parts_to_glb_bytes(scene: &SceneSpec, parts: &[Part]) -> Result<Vec<u8>, GltfError> {
    encode_glb(build_document(scene, parts, None)?)
}

/// Encodes `scene` as a *semantic* binary glTF: the same nodes, meshes and vertices as
/// [`to_glb_bytes`], with no materials and a per-vertex `COLOR_0` (`UNSIGNED_BYTE`
/// normalised `VEC4`, alpha 255) giving each vertex the colour `color_of(instance)` of its
/// instance — how HM3D's `*.semantic.glb` meshes encode the object a surface belongs to.
///
/// # Errors
/// [`GltfError::Encode`] on an (unexpected) serialisation failure.
pub fn to_semantic_glb_bytes(
    scene: &SceneSpec,
    color_of: &dyn Fn(InstanceId) -> [u8; 3],
) -> Result<Vec<u8>, GltfError> {
    let parts = crate::shapes::scene_parts(scene);
    encode_glb(build_document(scene, &parts, Some(color_of))?)
}

/// The GLB container around a document and its binary chunk.
fn encode_glb((root, bin): (json::Root, Vec<u8>)) -> Result<Vec<u8>, GltfError> {
    let json_bytes = root
        .to_vec()
        .map_err(|e| GltfError::Encode(e.to_string()))?;
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header {
            magic: *b"glTF",
            version: 2,
            // `to_vec` computes the real length (with chunk headers and padding).
            length: 0,
        },
        json: json_bytes.into(),
        bin: (!bin.is_empty()).then_some(bin.into()),
    };
    glb.to_vec().map_err(|e| GltfError::Encode(e.to_string()))
}

/// One node's worth of geometry before it is laid out in the buffer.
struct InstanceGeometry {
    instance: InstanceId,
    /// Node translation: centre of the instance's bounds (metres, world frame).
    origin: [f32; 3],
    /// One non-empty mesh per surface (colour and material), vertices relative to `origin`.
    by_surface: Vec<(Surface, TriMesh)>,
}

/// How a primitive renders: its sRGB albedo and its material (one glTF primitive each).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Surface {
    rgb: [u8; 3],
    material: Material,
}

/// Triangulates `parts` grouped by instance (in order of first appearance), then by surface.
fn triangulate(parts: &[Part]) -> Vec<InstanceGeometry> {
    let mut order: Vec<InstanceId> = Vec::new();
    let mut groups: HashMap<InstanceId, Vec<(Surface, TriMesh)>> = HashMap::new();
    for part in parts {
        let colors = groups.entry(part.instance).or_insert_with(|| {
            order.push(part.instance);
            Vec::new()
        });
        let surface = Surface {
            rgb: part.rgb,
            material: part.material,
        };
        let slot = match colors.iter().position(|(s, _)| *s == surface) {
            Some(i) => i,
            None => {
                colors.push((surface, TriMesh::default()));
                colors.len() - 1
            }
        };
        let mesh = &mut colors[slot].1;
        match part.primitive {
            Primitive::Box {
                center,
                half_extents,
            } => mesh.push_box(center, half_extents),
            Primitive::Cylinder {
                center,
                half_height,
                radius,
            } => mesh.push_cylinder(center, half_height, radius, CYLINDER_SEGMENTS),
        }
    }
    order
        .into_iter()
        .filter_map(|instance| {
            let mut by_surface = groups.remove(&instance)?;
            by_surface.retain(|(_, m)| !m.indices.is_empty());
            let all: Vec<[f32; 3]> = by_surface
                .iter()
                .flat_map(|(_, m)| m.positions.iter().copied())
                .collect();
            let (lo, hi) = super::mesh::bounds_of(&all)?;
            let origin = [0, 1, 2].map(|k| (lo[k] + hi[k]) / 2.0);
            for (_, m) in &mut by_surface {
                m.translate_to(origin);
            }
            Some(InstanceGeometry {
                instance,
                origin,
                by_surface,
            })
        })
        .collect()
}

/// Little-endian bytes of `f32` triples.
fn push_vec3s(out: &mut Vec<u8>, values: &[[f32; 3]]) {
    for v in values {
        for c in v {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
}

/// A JSON raw value for `extras`.
fn raw_extras(value: &serde_json::Value) -> Result<json::Extras, GltfError> {
    json::extras::RawValue::from_string(value.to_string())
        .map(Some)
        .map_err(|e| GltfError::Encode(e.to_string()))
}

/// Builds the glTF document and its binary buffer.
///
/// With `semantic_color`, every vertex also gets a `COLOR_0` of its instance's colour and no
/// primitive gets a material (see [`to_semantic_glb_bytes`]).
fn build_document(
    scene: &SceneSpec,
    parts: &[Part],
    semantic_color: Option<&dyn Fn(InstanceId) -> [u8; 3]>,
) -> Result<(json::Root, Vec<u8>), GltfError> {
    let geometry = triangulate(parts);
    let mut root = json::Root {
        asset: json::Asset {
            generator: Some(GENERATOR.to_owned()),
            ..Default::default()
        },
        ..Default::default()
    };

    // Lay out the three regions of the buffer.
    let (mut pos_bytes, mut nrm_bytes, mut idx_bytes) = (Vec::new(), Vec::new(), Vec::new());
    let mut col_bytes = Vec::new();
    struct Placed {
        pos_offset: usize,
        col_offset: usize,
        idx_offset: usize,
        vertex_count: usize,
        index_count: usize,
        min: [f32; 3],
        max: [f32; 3],
    }
    let mut placed: Vec<Vec<Placed>> = Vec::with_capacity(geometry.len());
    for g in &geometry {
        let mut per_node = Vec::with_capacity(g.by_surface.len());
        for (_, m) in &g.by_surface {
            // Never empty (see `triangulate`).
            let (min, max) = m.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
            per_node.push(Placed {
                pos_offset: pos_bytes.len(),
                col_offset: col_bytes.len(),
                idx_offset: idx_bytes.len(),
                vertex_count: m.positions.len(),
                index_count: m.indices.len(),
                min,
                max,
            });
            push_vec3s(&mut pos_bytes, &m.positions);
            push_vec3s(&mut nrm_bytes, &m.normals);
            if let Some(color_of) = semantic_color {
                let [r, gr, b] = color_of(g.instance);
                for _ in 0..m.positions.len() {
                    col_bytes.extend_from_slice(&[r, gr, b, 255]);
                }
            }
            for i in &m.indices {
                idx_bytes.extend_from_slice(&i.to_le_bytes());
            }
        }
        placed.push(per_node);
    }
    let mut bin =
        Vec::with_capacity(pos_bytes.len() + nrm_bytes.len() + idx_bytes.len() + col_bytes.len());
    let views = if pos_bytes.is_empty() {
        None
    } else {
        let buffer = root.push(json::Buffer {
            byte_length: USize64::from(
                pos_bytes.len() + nrm_bytes.len() + idx_bytes.len() + col_bytes.len(),
            ),
            name: None,
            uri: None,
            extensions: None,
            extras: None,
        });
        let mut view = |root: &mut json::Root,
                        bytes: &[u8],
                        name: &str,
                        target: json::buffer::Target,
                        stride: Option<usize>| {
            let offset = bin.len();
            bin.extend_from_slice(bytes);
            root.push(json::buffer::View {
                buffer,
                byte_length: USize64::from(bytes.len()),
                byte_offset: Some(USize64::from(offset)),
                byte_stride: stride.map(json::buffer::Stride),
                name: Some(name.to_owned()),
                target: Some(Valid(target)),
                extensions: None,
                extras: None,
            })
        };
        let pos = view(
            &mut root,
            &pos_bytes,
            "positions",
            json::buffer::Target::ArrayBuffer,
            Some(12),
        );
        let nrm = view(
            &mut root,
            &nrm_bytes,
            "normals",
            json::buffer::Target::ArrayBuffer,
            Some(12),
        );
        let idx = view(
            &mut root,
            &idx_bytes,
            "indices",
            json::buffer::Target::ElementArrayBuffer,
            None,
        );
        let col = (!col_bytes.is_empty()).then(|| {
            view(
                &mut root,
                &col_bytes,
                "colors",
                json::buffer::Target::ArrayBuffer,
                Some(4),
            )
        });
        Some((pos, nrm, idx, col))
    };

    // One material per distinct colour, named after the scene's colour name when some instance
    // uses exactly that albedo (parts also carry shades of their owner's colour).
    let mut materials: BTreeMap<[u8; 3], json::Index<json::Material>> = BTreeMap::new();
    let mut color_names: HashMap<[u8; 3], String> = HashMap::new();
    for g in &geometry {
        if let Some(meta) = meta_of(scene, g.instance) {
            color_names
                .entry(meta.rgb)
                .or_insert_with(|| meta.color.replace(' ', "_"));
        }
    }

    let mut children = Vec::with_capacity(geometry.len());
    for (g, placed) in geometry.iter().zip(&placed) {
        let Some((pos_view, nrm_view, idx_view, col_view)) = views else {
            break;
        };
        let meta = meta_of(scene, g.instance).unwrap_or_else(|| {
            tracing::warn!(instance = %g.instance, "exported part of an instance the scene does not list");
            NodeMeta {
                category: "unknown".to_owned(),
                room: None,
                material: Material::Plastic,
                color: "unknown".to_owned(),
                rgb: [0; 3],
            }
        });
        let mut primitives = Vec::with_capacity(placed.len());
        for ((surface, _), p) in g.by_surface.iter().zip(placed) {
            let rgb = &surface.rgb;
            let material = match materials.get(rgb) {
                _ if semantic_color.is_some() => None,
                Some(m) => Some(*m),
                None => {
                    let name = color_names.get(rgb).map_or("shade", String::as_str);
                    let [r, gr, b] = *rgb;
                    let m = root.push(json::Material {
                        name: Some(format!("{name}_{r:02x}{gr:02x}{b:02x}")),
                        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
                            base_color_factor: json::material::PbrBaseColorFactor([
                                srgb_to_linear(r),
                                srgb_to_linear(gr),
                                srgb_to_linear(b),
                                1.0,
                            ]),
                            metallic_factor: json::material::StrengthFactor(METALLIC),
                            roughness_factor: json::material::StrengthFactor(ROUGHNESS),
                            ..Default::default()
                        },
                        ..Default::default()
                    });
                    materials.insert(*rgb, m);
                    Some(m)
                }
            };
            let accessor = |root: &mut json::Root,
                            view,
                            offset: usize,
                            count: usize,
                            component: json::accessor::ComponentType,
                            type_: json::accessor::Type,
                            bounds: Option<([f32; 3], [f32; 3])>,
                            normalized: bool| {
                root.push(json::Accessor {
                    buffer_view: Some(view),
                    byte_offset: Some(USize64::from(offset)),
                    count: USize64::from(count),
                    component_type: Valid(json::accessor::GenericComponentType(component)),
                    extensions: None,
                    extras: None,
                    type_: Valid(type_),
                    min: bounds.map(|(lo, _)| serde_json::json!(lo)),
                    max: bounds.map(|(_, hi)| serde_json::json!(hi)),
                    name: None,
                    normalized,
                    sparse: None,
                })
            };
            use json::accessor::{ComponentType as C, Type as T};
            let positions = accessor(
                &mut root,
                pos_view,
                p.pos_offset,
                p.vertex_count,
                C::F32,
                T::Vec3,
                Some((p.min, p.max)),
                false,
            );
            let normals = accessor(
                &mut root,
                nrm_view,
                p.pos_offset,
                p.vertex_count,
                C::F32,
                T::Vec3,
                None,
                false,
            );
            let indices = accessor(
                &mut root,
                idx_view,
                p.idx_offset,
                p.index_count,
                C::U32,
                T::Scalar,
                None,
                false,
            );
            let mut attributes = BTreeMap::from([
                (Valid(json::mesh::Semantic::Positions), positions),
                (Valid(json::mesh::Semantic::Normals), normals),
            ]);
            if let Some(col_view) = col_view {
                let colors = accessor(
                    &mut root,
                    col_view,
                    p.col_offset,
                    p.vertex_count,
                    C::U8,
                    T::Vec4,
                    None,
                    true,
                );
                attributes.insert(Valid(json::mesh::Semantic::Colors(0)), colors);
            }
            primitives.push(json::mesh::Primitive {
                attributes,
                extensions: None,
                extras: raw_extras(&serde_json::json!({ "material": surface.material }))?,
                indices: Some(indices),
                material,
                mode: Valid(json::mesh::Mode::Triangles),
                targets: None,
            });
        }
        let name = format!("{}_{}", meta.category, g.instance);
        let mesh = root.push(json::Mesh {
            extensions: None,
            extras: None,
            name: Some(name.clone()),
            primitives,
            weights: None,
        });
        let mut extras = serde_json::json!({
            "instance": g.instance.0,
            "category": meta.category,
            "material": meta.material,
            "color": meta.color,
        });
        if let (Some(room), Some(map)) = (meta.room, extras.as_object_mut()) {
            map.insert("room".into(), serde_json::json!(room.0));
        }
        children.push(root.push(json::Node {
            mesh: Some(mesh),
            name: Some(name),
            translation: Some(g.origin),
            extras: raw_extras(&extras)?,
            ..Default::default()
        }));
    }

    let house = root.push(json::Node {
        name: Some(scene.scene_id.0.clone()),
        children: (!children.is_empty()).then_some(children),
        extras: raw_extras(&serde_json::json!({
            "scene_id": scene.scene_id.0,
            "seed": scene.seed,
            "generator": "scope-sim",
        }))?,
        ..Default::default()
    });
    let scene_index = root.push(json::Scene {
        extensions: None,
        extras: None,
        name: Some(scene.scene_id.0.clone()),
        nodes: vec![house],
    });
    root.scene = Some(scene_index);
    Ok((root, bin))
}
