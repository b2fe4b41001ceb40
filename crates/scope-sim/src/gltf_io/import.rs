//! Reading triangle meshes with per-node category metadata from glTF.
//!
//! The importer walks the node hierarchy of the default scene (the first scene when none is
//! marked; every root node when the file has no scene), composing node transforms from the root
//! down, and turns every triangle primitive of every mesh node into an [`ImportedMesh`] in world
//! coordinates. Primitives it cannot use (points, lines, strips, sparse or quantised positions)
//! are skipped with a `tracing::warn!`; data that contradict the file's own declarations (an
//! accessor running past its buffer view, an index past the vertex count, a non-finite position)
//! are an error naming the element.
//!
//! Metadata per node, in order of preference: `extras.instance` (a positive integer; otherwise
//! a fresh id above every id the file uses), `extras.category` (otherwise the node name without
//! a trailing `_<digits>` or `.<digits>`: `chair_12` → `chair`; otherwise the mesh name;
//! otherwise `object`), `extras.room`. Per primitive: the material from the primitive's
//! `extras.material`, else the node's, else plastic; the colour from the primitive material's
//! `baseColorFactor`, converted from linear back to sRGB.

use super::GltfError;
use super::mesh::{bounds_of, linear_to_srgb};
use crate::raycast::RayWorld;
use crate::scene::Material;
use scope_core::ids::{InstanceId, RoomId};
use std::collections::{BTreeMap, HashSet};
use std::path::Path;

/// The category given to a node that has neither `extras.category` nor a usable name.
const FALLBACK_CATEGORY: &str = "object";

/// One triangle mesh in world coordinates (metres, habitat frame = glTF frame).
#[derive(Clone, Debug, PartialEq)]
pub struct ImportedMesh {
    /// The node's name (`node_<index>` when it has none).
    pub name: String,
    /// Category (see the module doc for where it comes from).
    pub category: String,
    /// Instance id (non-zero); all primitives of one node share it.
    pub instance: InstanceId,
    /// Room, when the node's `extras.room` says so.
    pub room: Option<RoomId>,
    /// Surface material from the primitive's or else the node's `extras.material` (plastic when
    /// both are absent).
    pub material: Material,
    /// Vertex positions (metres, world frame).
    pub vertices: Vec<[f32; 3]>,
    /// Triangles, counter-clockwise seen from the front, indices into `vertices`.
    pub indices: Vec<[u32; 3]>,
    /// sRGB albedo.
    pub rgb: [u8; 3],
}

impl ImportedMesh {
    /// World-aligned bounding box `(min, max)` of the vertices (metres); `None` when empty.
    pub fn aabb(&self) -> Option<([f32; 3], [f32; 3])> {
        bounds_of(&self.vertices)
    }
}

/// Every triangle mesh of a glTF file.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportedScene {
    /// Where it came from (the file path, or the origin given to [`import_slice`]).
    pub source: String,
    /// The meshes, one per triangle primitive of each mesh node, in hierarchy order.
    pub meshes: Vec<ImportedMesh>,
}

impl ImportedScene {
    /// The distinct instances with their categories, ordered by id.
    pub fn instances(&self) -> BTreeMap<InstanceId, &str> {
        self.meshes
            .iter()
            .map(|m| (m.instance, m.category.as_str()))
            .collect()
    }

    /// Bounding box `(min, max)` of all meshes of one instance (metres); `None` when the
    /// instance has no vertices here.
    pub fn instance_aabb(&self, id: InstanceId) -> Option<([f32; 3], [f32; 3])> {
        let boxes: Vec<[f32; 3]> = self
            .meshes
            .iter()
            .filter(|m| m.instance == id)
            .filter_map(ImportedMesh::aabb)
            .flat_map(|(lo, hi)| [lo, hi])
            .collect();
        bounds_of(&boxes)
    }

    /// Total number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.meshes.iter().map(|m| m.indices.len()).sum()
    }

    /// Adds every mesh to `world` (with its instance id, albedo and material).
    ///
    /// # Errors
    /// [`GltfError::Ray`] naming the source and the node of the first mesh the world refuses
    /// (meshes before it stay added).
    pub fn add_to_ray_world(self, world: &mut RayWorld) -> Result<(), GltfError> {
        for m in self.meshes {
            world
                .add_mesh(m.vertices, m.indices, m.instance, m.rgb, m.material)
                .map_err(|source| GltfError::Ray {
                    path: self.source.clone(),
                    mesh: m.name,
                    source,
                })?;
        }
        Ok(())
    }

    /// The ray-cast world made of these meshes alone, the one the renderer casts into.
    ///
    /// # Errors
    /// As [`ImportedScene::add_to_ray_world`].
    pub fn into_ray_world(self) -> Result<RayWorld, GltfError> {
        let mut world = RayWorld::empty();
        self.add_to_ray_world(&mut world)?;
        Ok(world)
    }
}

/// Reads the triangle meshes of a `.glb` (or `.gltf`, whose external buffers are resolved
/// next to it) file.
///
/// # Errors
/// [`GltfError::Io`] when the file cannot be read, [`GltfError::Parse`] when it is not valid
/// glTF 2.0, [`GltfError::Invalid`] when its data contradict its declarations; all name `path`.
pub fn import_glb(path: &Path) -> Result<ImportedScene, GltfError> {
    let origin = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| GltfError::Io {
        path: origin.clone(),
        source,
    })?;
    import_slice(&bytes, path.parent(), &origin)
}

/// Reads the triangle meshes of glTF bytes (GLB or JSON). External buffer URIs are resolved
/// against `base_dir` (refused when `None`); `origin` names the data in errors.
///
/// # Errors
/// As [`import_glb`], naming `origin`.
pub fn import_slice(
    bytes: &[u8],
    base_dir: Option<&Path>,
    origin: &str,
) -> Result<ImportedScene, GltfError> {
    let parse = |source| GltfError::Parse {
        path: origin.to_owned(),
        source,
    };
    check_glb_header(bytes, origin)?;
    // Parsed first and validated after our own check of what the validator reads unchecked.
    let gltf::Gltf { document, blob } =
        gltf::Gltf::from_slice_without_validation(bytes).map_err(parse)?;
    let json = document.into_json();
    check_position_accessors(&json, origin)?;
    let document = gltf::Document::from_json(json).map_err(parse)?;
    let buffers = gltf::import_buffers(&document, base_dir, blob).map_err(parse)?;
    let ctx = Ctx {
        origin,
        buffers: &buffers,
    };

    let roots: Vec<gltf::Node> = match document
        .default_scene()
        .or_else(|| document.scenes().next())
    {
        Some(scene) => scene.nodes().collect(),
        None => {
            let children: HashSet<usize> = document
                .nodes()
                .flat_map(|n| n.children().map(|c| c.index()))
                .collect();
            document
                .nodes()
                .filter(|n| !children.contains(&n.index()))
                .collect()
        }
    };

    // Depth-first, parents before children, each node once (a file with a cycle or a node
    // listed twice is read as a tree).
    let mut seen = HashSet::new();
    let mut stack: Vec<(gltf::Node, Mat4)> =
        roots.into_iter().rev().map(|n| (n, IDENTITY)).collect();
    let mut pending: Vec<(NodeMeta, Vec<ImportedMesh>)> = Vec::new();
    while let Some((node, parent)) = stack.pop() {
        if !seen.insert(node.index()) {
            tracing::warn!(
                source = origin,
                node = node.index(),
                "node reached twice; read once"
            );
            continue;
        }
        let world = mat_mul(&parent, &node.transform().matrix());
        let children: Vec<gltf::Node> = node.children().collect();
        for child in children.into_iter().rev() {
            stack.push((child, world));
        }
        if let Some(mesh) = node.mesh() {
            let meta = node_meta(&node, &mesh, origin);
            let meshes = read_mesh(&ctx, &mesh, &world, &meta)?;
            if !meshes.is_empty() {
                pending.push((meta, meshes));
            }
        }
    }

    // Explicit ids stay; nodes without one get fresh ids above all explicit ones.
    let mut next = pending
        .iter()
        .filter_map(|(meta, _)| meta.instance)
        .map(|id| id.0)
        .max()
        .unwrap_or(0)
        .saturating_add(1);
    let mut out = Vec::new();
    for (meta, meshes) in pending {
        let instance = match meta.instance {
            Some(id) => id,
            None => {
                let id = InstanceId(next);
                next = next.saturating_add(1);
                id
            }
        };
        out.extend(meshes.into_iter().map(|m| ImportedMesh { instance, ..m }));
    }
    tracing::debug!(
        source = origin,
        meshes = out.len(),
        triangles = out.iter().map(|m| m.indices.len()).sum::<usize>(),
        "imported glTF"
    );
    Ok(ImportedScene {
        source: origin.to_owned(),
        meshes: out,
    })
}

/// Size of the GLB header: magic, version, total length (bytes).
const GLB_HEADER_BYTES: u32 = 12;

/// Refuses a GLB whose header declares a total length shorter than the header itself, which
/// the `gltf` reader (1.4) subtracts without a check (a panic in debug builds, a wrapped length in
/// release ones). Everything else about the header is left to the reader.
fn check_glb_header(bytes: &[u8], origin: &str) -> Result<(), GltfError> {
    let Some(length) = bytes
        .strip_prefix(b"glTF")
        .and_then(|rest| rest.get(4..8))
        .and_then(|b| <[u8; 4]>::try_from(b).ok())
        .map(u32::from_le_bytes)
    else {
        return Ok(());
    };
    if length < GLB_HEADER_BYTES {
        return Err(GltfError::Invalid {
            path: origin.to_owned(),
            field: "GLB header length".into(),
            message: format!(
                "declares {length} bytes in all, less than the {GLB_HEADER_BYTES}-byte header"
            ),
        });
    }
    Ok(())
}

/// Refuses a primitive whose `POSITION` attribute names an accessor the file does not have:
/// the `gltf` validator (1.4) looks that accessor up without a bounds check and panics.
fn check_position_accessors(json: &gltf::json::Root, origin: &str) -> Result<(), GltfError> {
    let positions = gltf::json::validation::Checked::Valid(gltf::Semantic::Positions);
    for (m, mesh) in json.meshes.iter().enumerate() {
        for (p, prim) in mesh.primitives.iter().enumerate() {
            if let Some(index) = prim.attributes.get(&positions)
                && index.value() >= json.accessors.len()
            {
                return Err(GltfError::Invalid {
                    path: origin.to_owned(),
                    field: format!("meshes[{m}].primitives[{p}].attributes.POSITION"),
                    message: format!(
                        "accessor {} does not exist (the file has {} accessors)",
                        index.value(),
                        json.accessors.len()
                    ),
                });
            }
        }
    }
    Ok(())
}

/// What the reading of one file needs everywhere.
struct Ctx<'a> {
    origin: &'a str,
    buffers: &'a [gltf::buffer::Data],
}

impl Ctx<'_> {
    fn invalid(&self, field: String, message: String) -> GltfError {
        GltfError::Invalid {
            path: self.origin.to_owned(),
            field,
            message,
        }
    }
}

/// Column-major 4×4 matrix, as glTF stores it (`m[column][row]`).
type Mat4 = [[f32; 4]; 4];

const IDENTITY: Mat4 = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// `a * b` for column-major matrices.
fn mat_mul(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut out = [[0.0; 4]; 4];
    for (c, col) in out.iter_mut().enumerate() {
        for (r, v) in col.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[k][r] * b[c][k]).sum();
        }
    }
    out
}

/// `m * [p, 1]` (an affine transform; the projective row is ignored, as glTF requires it to be
/// `0 0 0 1`).
fn transform_point(m: &Mat4, p: [f32; 3]) -> [f32; 3] {
    [0, 1, 2].map(|r| m[0][r] * p[0] + m[1][r] * p[1] + m[2][r] * p[2] + m[3][r])
}

/// Determinant of the linear (upper-left 3×3) part.
fn det3(m: &Mat4) -> f32 {
    m[0][0] * (m[1][1] * m[2][2] - m[2][1] * m[1][2])
        - m[1][0] * (m[0][1] * m[2][2] - m[2][1] * m[0][2])
        + m[2][0] * (m[0][1] * m[1][2] - m[1][1] * m[0][2])
}

/// The part of a primitive's `extras` the importer reads (the exporter writes the material of
/// each primitive, which may differ from its node's).
#[derive(serde::Deserialize)]
struct PrimitiveExtras {
    #[serde(default)]
    material: Option<Material>,
}

/// Metadata of one mesh node, before ids are assigned.
#[derive(Clone, Debug)]
struct NodeMeta {
    name: String,
    category: String,
    instance: Option<InstanceId>,
    room: Option<RoomId>,
    material: Material,
}

/// The category a node name implies: lower case, spaces as `_`, without a trailing
/// `_<digits>` or `.<digits>` (`chair_12` → `chair`, `Kitchen Counter.003` → `kitchen_counter`);
/// `None` when nothing is left.
pub(super) fn category_from_name(name: &str) -> Option<String> {
    let mut s = name.trim();
    loop {
        let stripped = s
            .rsplit_once(['_', '.'])
            .filter(|(_, tail)| !tail.is_empty() && tail.bytes().all(|b| b.is_ascii_digit()))
            .map(|(head, _)| head);
        match stripped {
            Some(head) => s = head,
            None => break,
        }
    }
    let category = s.trim().to_lowercase().replace([' ', '-'], "_");
    (!category.is_empty() && !category.bytes().all(|b| b.is_ascii_digit())).then_some(category)
}

/// Reads a node's metadata from its extras and names, warning about extras of the wrong type.
fn node_meta(node: &gltf::Node, mesh: &gltf::Mesh, origin: &str) -> NodeMeta {
    let name = node
        .name()
        .map_or_else(|| format!("node_{}", node.index()), str::to_owned);
    let extras: serde_json::Map<String, serde_json::Value> = match node.extras() {
        Some(raw) => match serde_json::from_str::<serde_json::Value>(raw.get()) {
            Ok(serde_json::Value::Object(map)) => map,
            _ => {
                tracing::warn!(source = origin, node = %name, "node extras are not a JSON object; ignored");
                serde_json::Map::new()
            }
        },
        None => serde_json::Map::new(),
    };
    let warn_type = |key: &str| {
        tracing::warn!(source = origin, node = %name, key, "node extras key has the wrong type; ignored");
    };
    let id_of = |key: &str| -> Option<u32> {
        let v = extras.get(key)?;
        let id = v.as_u64().and_then(|x| u32::try_from(x).ok());
        if id.is_none() {
            warn_type(key);
        }
        id
    };
    let instance = id_of("instance").filter(|&i| i != 0).map(InstanceId);
    let room = id_of("room").map(RoomId);
    let category = extras
        .get("category")
        .and_then(|v| {
            let c = v.as_str().map(str::trim).filter(|c| !c.is_empty());
            if c.is_none() {
                warn_type("category");
            }
            c.map(str::to_owned)
        })
        .or_else(|| node.name().and_then(category_from_name))
        .or_else(|| mesh.name().and_then(category_from_name))
        .unwrap_or_else(|| FALLBACK_CATEGORY.to_owned());
    let material = extras
        .get("material")
        .and_then(|v| {
            let m = serde_json::from_value::<Material>(v.clone()).ok();
            if m.is_none() {
                warn_type("material");
            }
            m
        })
        .unwrap_or(Material::Plastic);
    NodeMeta {
        name,
        category,
        instance,
        room,
        material,
    }
}

/// The triangle primitives of `mesh` at `world`, in world coordinates.
fn read_mesh(
    ctx: &Ctx,
    mesh: &gltf::Mesh,
    world: &Mat4,
    meta: &NodeMeta,
) -> Result<Vec<ImportedMesh>, GltfError> {
    let mirrored = det3(world) < 0.0;
    let mut out = Vec::new();
    for prim in mesh.primitives() {
        let field = format!("meshes[{}].primitives[{}]", mesh.index(), prim.index());
        let skip = |why: &str| {
            tracing::warn!(source = ctx.origin, node = %meta.name, primitive = %field, "skipped: {why}");
        };
        if prim.mode() != gltf::mesh::Mode::Triangles {
            skip(&format!(
                "mode {:?}, only triangles are imported",
                prim.mode()
            ));
            continue;
        }
        let Some(pos_acc) = prim.get(&gltf::Semantic::Positions) else {
            skip("no POSITION attribute");
            continue;
        };
        use gltf::accessor::{DataType, Dimensions};
        if pos_acc.data_type() != DataType::F32
            || pos_acc.dimensions() != Dimensions::Vec3
            || pos_acc.normalized()
        {
            skip("POSITION is not float VEC3 (quantised positions are not supported)");
            continue;
        }
        let pos_field = format!("{field}.attributes.POSITION");
        let Some(raw) = accessor_bytes(ctx, &pos_acc, &pos_field, &skip)? else {
            continue;
        };
        let mut vertices = Vec::with_capacity(raw.count);
        for i in 0..raw.count {
            let e = raw.element(i);
            let local = [0, 1, 2].map(|k| f32_at(e, 4 * k));
            let p = transform_point(world, local);
            if !p.iter().all(|c| c.is_finite()) {
                return Err(ctx.invalid(
                    format!("{pos_field}[{i}]"),
                    format!("position {local:?} is not finite in the world frame"),
                ));
            }
            vertices.push(p);
        }

        let flat: Vec<u32> = match prim.indices() {
            None => (0..u32::try_from(raw.count).unwrap_or(u32::MAX)).collect(),
            Some(idx_acc) => {
                let idx_field = format!("{field}.indices");
                if idx_acc.dimensions() != Dimensions::Scalar {
                    return Err(ctx.invalid(idx_field, "indices must be SCALAR".into()));
                }
                let Some(rawi) = accessor_bytes(ctx, &idx_acc, &idx_field, &skip)? else {
                    continue;
                };
                let read: fn(&[u8]) -> u32 = match idx_acc.data_type() {
                    DataType::U8 => |e| u32::from(e[0]),
                    DataType::U16 => |e| u32::from(u16::from_le_bytes([e[0], e[1]])),
                    DataType::U32 => |e| u32::from_le_bytes([e[0], e[1], e[2], e[3]]),
                    other => {
                        return Err(ctx.invalid(
                            idx_field,
                            format!("index component type {other:?} is not an unsigned integer"),
                        ));
                    }
                };
                let mut flat = Vec::with_capacity(rawi.count);
                for i in 0..rawi.count {
                    let v = read(rawi.element(i));
                    if v as usize >= vertices.len() {
                        return Err(ctx.invalid(
                            format!("{idx_field}[{i}]"),
                            format!("index {v} is past the {} vertices", vertices.len()),
                        ));
                    }
                    flat.push(v);
                }
                flat
            }
        };
        if !flat.len().is_multiple_of(3) {
            tracing::warn!(
                source = ctx.origin,
                primitive = %field,
                "{} indices is not a multiple of 3; the last {} ignored",
                flat.len(),
                flat.len() % 3
            );
        }
        let indices: Vec<[u32; 3]> = flat
            .chunks_exact(3)
            .map(|t| {
                if mirrored {
                    [t[0], t[2], t[1]]
                } else {
                    [t[0], t[1], t[2]]
                }
            })
            .collect();
        if indices.is_empty() {
            skip("no triangles");
            continue;
        }
        let [r, g, b, _] = prim.material().pbr_metallic_roughness().base_color_factor();
        let material = prim
            .extras()
            .as_ref()
            .and_then(|raw| serde_json::from_str::<PrimitiveExtras>(raw.get()).ok())
            .and_then(|e| e.material)
            .unwrap_or(meta.material);
        out.push(ImportedMesh {
            name: meta.name.clone(),
            category: meta.category.clone(),
            // Replaced once every node's explicit id is known.
            instance: meta.instance.unwrap_or(InstanceId::NONE),
            room: meta.room,
            material,
            vertices,
            indices,
            rgb: [linear_to_srgb(r), linear_to_srgb(g), linear_to_srgb(b)],
        });
    }
    Ok(out)
}

/// The elements of one accessor, bounds-checked against its view and buffer.
struct RawElements<'a> {
    data: &'a [u8],
    stride: usize,
    size: usize,
    count: usize,
}

impl RawElements<'_> {
    /// The bytes of element `i` (`i < count`).
    fn element(&self, i: usize) -> &[u8] {
        let start = i * self.stride;
        &self.data[start..start + self.size]
    }
}

/// Little-endian `f32` at byte `at` of `e`.
fn f32_at(e: &[u8], at: usize) -> f32 {
    f32::from_le_bytes([e[at], e[at + 1], e[at + 2], e[at + 3]])
}

/// Locates an accessor's elements. `Ok(None)` (after `skip` warned) for encodings the importer
/// does not read (sparse, no buffer view); an error when the declared ranges do not fit.
fn accessor_bytes<'a>(
    ctx: &Ctx<'a>,
    acc: &gltf::Accessor,
    field: &str,
    skip: &dyn Fn(&str),
) -> Result<Option<RawElements<'a>>, GltfError> {
    if acc.sparse().is_some() {
        skip(&format!("{field} is a sparse accessor"));
        return Ok(None);
    }
    let Some(view) = acc.view() else {
        skip(&format!("{field} has no buffer view"));
        return Ok(None);
    };
    let size = acc.size();
    let stride = view.stride().unwrap_or(size);
    if stride < size {
        return Err(ctx.invalid(
            field.to_owned(),
            format!("byteStride {stride} is smaller than an element ({size} bytes)"),
        ));
    }
    let buffer = ctx
        .buffers
        .get(view.buffer().index())
        .map(|d| &d[..])
        .ok_or_else(|| ctx.invalid(field.to_owned(), "its buffer is missing".into()))?;
    let count = acc.count();
    let view_end = view.offset().checked_add(view.length());
    let start = view.offset().checked_add(acc.offset());
    let needed = match count {
        0 => Some(0),
        n => (n - 1)
            .checked_mul(stride)
            .and_then(|x| x.checked_add(size)),
    };
    let end = start.zip(needed).and_then(|(s, n)| s.checked_add(n));
    match (start, end, view_end) {
        (Some(start), Some(end), Some(view_end)) if end <= view_end && view_end <= buffer.len() => {
            Ok(Some(RawElements {
                data: &buffer[start..end],
                stride,
                size,
                count,
            }))
        }
        _ => Err(ctx.invalid(
            field.to_owned(),
            format!(
                "{count} elements of {size} bytes (stride {stride}) at offset {} do not fit in \
                 buffer view {} ({} bytes at {} in a {}-byte buffer)",
                acc.offset(),
                view.index(),
                view.length(),
                view.offset(),
                buffer.len()
            ),
        )),
    }
}
