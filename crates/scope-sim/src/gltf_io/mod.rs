//! glTF 2.0 export and import.
//!
//! **Export** ([`export_glb`], [`to_glb_bytes`]) writes a
//! [`SceneSpec`](crate::scene::SceneSpec) as one binary glTF (`.glb`) that any viewer opens: one
//! node per object instance and per structural element, named `<category>_<instance>` and
//! carrying its metadata as `extras` (`{"instance", "category", "room"?, "material", "color"}`),
//! all under one root node named after the scene. Each instance's mesh has one primitive per
//! surface (colour and material; the part's material is in the primitive's `extras`),
//! flat-shaded (per-face normals), with `u32` indices; there is one glTF material per distinct
//! colour, whose `baseColorFactor` is the sRGB albedo converted to linear. The geometry is that of
//! [`crate::shapes`], so the file shows what the renderer sees.
//!
//! **Import** ([`import_glb`], [`import_slice`]) reads the triangle meshes of any glTF 2.0 file
//! (`.glb`, or `.gltf` with embedded or side-by-side buffers): every mesh node of the default
//! scene (or of all root nodes when there is no scene), with node transforms applied down the
//! hierarchy, category and instance id from `extras` or, failing that, the node name
//! (`chair_12` → `chair`). [`ImportedScene::into_ray_world`] turns the result into the same
//! ray-cast world the renderer uses, so real meshes can replace the procedural houses.
//!
//! Frames: habitat frame = glTF frame (metres, y up, right-handed), so coordinates are copied
//! as they are.

mod export;
mod import;
pub mod mesh;

pub use export::{export_glb, to_glb_bytes, to_semantic_glb_bytes};
pub use import::{ImportedMesh, ImportedScene, import_glb, import_slice};

#[cfg(test)]
mod tests;
#[cfg(test)]
mod validator_tests;

/// Errors exporting or importing glTF.
#[derive(Debug, thiserror::Error)]
pub enum GltfError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The bytes are not a valid glTF 2.0 document (bad GLB header, JSON syntax, a dangling
    /// index, a buffer that cannot be loaded...).
    #[error("{path}: not a valid glTF 2.0 file: {source}")]
    Parse {
        /// The file (or `<memory>`).
        path: String,
        /// What the glTF reader reported.
        source: gltf::Error,
    },
    /// The document parsed but its data break a rule the importer relies on (an accessor that
    /// runs past its buffer, an index past the vertex count, a non-finite position...).
    #[error("{path}: {field}: {message}")]
    Invalid {
        /// The file (or `<memory>`).
        path: String,
        /// The offending element (`meshes[2].primitives[0].indices`).
        field: String,
        /// The rule it breaks.
        message: String,
    },
    /// The document could not be encoded (only on a serialisation failure).
    #[error("cannot encode glTF: {0}")]
    Encode(String),
    /// An imported mesh was refused by the ray-cast world.
    #[error("{path}: mesh `{mesh}`: {source}")]
    Ray {
        /// The file the mesh came from.
        path: String,
        /// The mesh's node name.
        mesh: String,
        /// The ray-cast world's error.
        source: crate::raycast::RayError,
    },
}
