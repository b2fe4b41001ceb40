//! Writing a generated house as an HM3D v0.2 scene folder, so that habitat-sim (or the bridge's
//! test stand-in for it) loads it exactly as it loads an HM3D scene.
//!
//! [`export_hm3d`] writes, for the house `S` under the dataset root `R`:
//!
//! ```text
//! R/val/00900-S/S.basis.glb      the RGB mesh: our glTF export (gltf_io::to_glb_bytes)
//! R/val/00900-S/S.semantic.glb   the same nodes and vertices, no materials, per-vertex
//!                                COLOR_0 = semantic_color(instance) (HM3D's semantic mesh)
//! R/val/00900-S/S.semantic.txt   HM3D's semantic annotations (below)
//! R/val/00900-S/S.basis.navmesh  our navigable grid as `scope-standin-navmesh/1` JSON (below)
//! ```
//!
//! Every generated scene goes under split `val` with number `00900`
//! ([`Hm3dScene::generated`]): the reference's rule puts numbers ≥ 800 in `val`, and the id
//! after the dash is the scene id, so `00900-gen-7` names `gen-7`.
//!
//! **`ID.semantic.txt`** is the format habitat-sim 0.2.5 reads for HM3D
//! (`SemanticScene::loadHM3DHouse`, `src/esp/scene/HM3DSemanticScene.cpp`): a first line
//! containing `HM3D Semantic Annotations`, then one line per object,
//! `<instance id>,<RRGGBB hex>,"<category>",<region id>`, e.g. `12,2E55A4,"chair",3`. The id
//! is our renderer's instance id (so a GOAT `object_id` suffix, `chair_12` → 12, is the
//! semantic sensor's id), the colour is [`semantic_color`] of it (the colour of its vertices in
//! the semantic mesh, which is how habitat maps a surface to the id), the category is ours
//! (`floor`, `wall`, `ceiling`, `door` for structure), and the region is the room id (−1 for
//! structure that belongs to no room). Every instance of the scene — objects and structure —
//! has a line, in increasing id order.
//!
//! **`ID.basis.navmesh`** cannot be a Recast/Detour navmesh here (nothing on this machine
//! writes one). It is our [`NavGrid`] as JSON, the format the stand-in's `PathFinder` loads:
//!
//! ```text
//! {"format": "scope-standin-navmesh/1", "cell_m": 0.05, "origin_xz": [x0, z0],
//!  "floor_y": 0.0, "rows": ["##..##", ...], "generator": "scope-sim", "scene": "gen-7"}
//! ```
//!
//! Row `r` (along +z), column `c` (along +x) is the cell `[x0 + c·cell, x0 + (c+1)·cell) ×
//! [z0 + r·cell, z0 + (r+1)·cell)`; `.` is navigable (the grid's navigable mask: inflated by the
//! agent radius, small islands removed), `#` is not. Real habitat-sim reads a Recast file at
//! that path; to run these scenes in real habitat-sim, recompute the navmesh there
//! (`sim.recompute_navmesh`) and save it over this file.
//!
//! Frames: habitat frame = glTF frame (metres, y up, right-handed); nothing is rotated. Loaded
//! without a scene dataset config, habitat-sim treats a `.glb` stage as y-up, which is what
//! this is.

use crate::episodes::hm3d::{Hm3dFiles, Hm3dScene};
use crate::gltf_io::{self, GltfError};
use crate::nav::{NavError, NavGrid};
use crate::scene::SceneSpec;
use scope_core::config::ScopeConfig;
use scope_core::ids::{InstanceId, SceneId};
use std::fmt::Write as _;
use std::path::Path;

/// The first line of `ID.semantic.txt` (habitat-sim looks for it in the first line).
pub const SEMANTIC_TXT_HEADER: &str = "HM3D Semantic Annotations";

/// The `format` of the navmesh file the stand-in reads.
pub const NAVMESH_FORMAT: &str = "scope-standin-navmesh/1";

/// Errors writing an HM3D scene folder.
#[derive(Debug, thiserror::Error)]
pub enum Hm3dExportError {
    /// A file or folder could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A glTF file could not be encoded.
    #[error("{path}: {source}")]
    Gltf {
        /// The file being written.
        path: String,
        /// The encoder's error.
        source: GltfError,
    },
    /// The navigable grid of the scene could not be built.
    #[error("scene {scene}: {source}")]
    Nav {
        /// The scene.
        scene: String,
        /// The grid's error.
        source: NavError,
    },
}

/// Where [`export_hm3d`] writes the files of `scene` under `root`: the scan folder of a
/// generated house, `<root>/val/00900-<scene>` ([`Hm3dScene::generated`]).
pub fn scene_paths(root: &Path, scene: &SceneId) -> Hm3dFiles {
    Hm3dScene::generated(&scene.0).files(root)
}

/// The semantic-mesh colour of an instance, as sRGB bytes `[r, g, b]`.
///
/// A bijection of the 24-bit id (multiplication by an odd constant modulo 2²⁴), so distinct
/// ids below 2²⁴ get distinct colours, nearby ids get unlike colours (easy to tell apart in an
/// image), and id 0 — HM3D's "Unknown" object, colour `000000` — is the only id that is black.
pub fn semantic_color(id: InstanceId) -> [u8; 3] {
    let v = id.0.wrapping_mul(0x005B_D1E9) & 0x00FF_FFFF;
    [(v >> 16) as u8, (v >> 8) as u8, v as u8]
}

/// `[r, g, b]` as HM3D writes it: six upper-case hex digits, no `#`.
pub fn hex_color(rgb: [u8; 3]) -> String {
    format!("{:02X}{:02X}{:02X}", rgb[0], rgb[1], rgb[2])
}

/// The content of `ID.semantic.txt` for `scene` (see the module docs for the format).
pub fn semantic_txt(scene: &SceneSpec) -> String {
    let mut rows: Vec<(u32, &str, i64)> = scene
        .objects
        .iter()
        .map(|o| (o.instance.0, o.category.as_str(), i64::from(o.room.0)))
        .chain(scene.structure.iter().map(|s| {
            (
                s.instance.0,
                s.kind.category(),
                s.room.map_or(-1, |r| i64::from(r.0)),
            )
        }))
        .filter(|(id, _, _)| *id != InstanceId::NONE.0)
        .collect();
    rows.sort_by_key(|r| r.0);
    let mut out = String::with_capacity(32 * (rows.len() + 1));
    out.push_str(SEMANTIC_TXT_HEADER);
    out.push('\n');
    for (id, category, region) in rows {
        // The category sits between double quotes; ours never contain one.
        let category = category.replace('"', "'");
        let hex = hex_color(semantic_color(InstanceId(id)));
        let _ = writeln!(out, "{id},{hex},\"{category}\",{region}");
    }
    out
}

/// The content of `ID.basis.navmesh` for `nav` (see the module docs for the format).
pub fn navmesh_json(scene: &SceneId, nav: &NavGrid) -> serde_json::Value {
    let mask = nav.navigable_mask();
    let rows: Vec<String> = (0..nav.height())
        .map(|j| {
            (0..nav.width())
                .map(|i| if mask[j * nav.width() + i] { '.' } else { '#' })
                .collect()
        })
        .collect();
    serde_json::json!({
        "format": NAVMESH_FORMAT,
        "cell_m": nav.cell_m(),
        "origin_xz": nav.origin_xz(),
        "floor_y": nav.floor_y(),
        "rows": rows,
        "generator": "scope-sim",
        "scene": scene.0,
    })
}

/// Writes `scene` and its navigable grid `nav` as an HM3D scene folder under `root` (see the
/// module docs); returns the paths written. Existing files are overwritten.
///
/// # Errors
/// [`Hm3dExportError::Io`] naming the file or folder that cannot be written,
/// [`Hm3dExportError::Gltf`] when a mesh cannot be encoded.
pub fn export_hm3d(
    scene: &SceneSpec,
    nav: &NavGrid,
    root: &Path,
) -> Result<Hm3dFiles, Hm3dExportError> {
    let paths = scene_paths(root, &scene.scene_id);
    std::fs::create_dir_all(&paths.dir).map_err(io_err(&paths.dir))?;
    let gltf_err = |path: &Path| {
        let path = path.display().to_string();
        move |source| Hm3dExportError::Gltf { path, source }
    };
    let basis = gltf_io::to_glb_bytes(scene).map_err(gltf_err(&paths.mesh))?;
    write(&paths.mesh, &basis)?;
    let semantic = gltf_io::to_semantic_glb_bytes(scene, &semantic_color)
        .map_err(gltf_err(&paths.semantic_mesh))?;
    write(&paths.semantic_mesh, &semantic)?;
    write(&paths.semantic_txt, semantic_txt(scene).as_bytes())?;
    let navmesh = navmesh_json(&scene.scene_id, nav).to_string();
    write(&paths.navmesh, navmesh.as_bytes())?;
    tracing::info!(scene = %scene.scene_id, dir = %paths.dir.display(), "wrote HM3D scene folder");
    Ok(paths)
}

/// [`export_hm3d`] with the navigable grid built as [`crate::sim_world::SimWorld::new`] builds
/// it (the agent and navigation settings of `cfg`).
///
/// # Errors
/// [`Hm3dExportError::Nav`] when the grid cannot be built, else as [`export_hm3d`].
pub fn export_hm3d_with_config(
    scene: &SceneSpec,
    cfg: &ScopeConfig,
    root: &Path,
) -> Result<Hm3dFiles, Hm3dExportError> {
    let nav = NavGrid::try_build(scene, &cfg.agent, &cfg.navigation).map_err(|source| {
        Hm3dExportError::Nav {
            scene: scene.scene_id.0.clone(),
            source,
        }
    })?;
    export_hm3d(scene, &nav, root)
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), Hm3dExportError> {
    std::fs::write(path, bytes).map_err(io_err(path))
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> Hm3dExportError + '_ {
    move |source| Hm3dExportError::Io {
        path: path.display().to_string(),
        source,
    }
}

#[cfg(test)]
mod tests;
