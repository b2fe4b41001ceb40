//! # scope-sim
//!
//! The embedded simulator: everything SCOPE-rs needs to run episodes without Habitat or HM3D.
//!
//! - [`scene`]: procedural houses ([`scene::SceneSpec`], serde JSON, deterministic per seed),
//!   furnished from the HM3D category/room priors.
//! - [`shapes`]: how each object and structural element is built from primitives (shared by the
//!   renderer, the navigable grid and the glTF exporter).
//! - [`raycast`]: the parry3d world (a top-level BVH over primitives) that rays are cast into.
//! - [`render`]: the renderer (RGB with Lambert shading and procedural textures precomputed
//!   once per process into tiling tables, planar depth, instance ids) writing into
//!   caller-provided buffers, in parallel with rayon: ray cast, or rasterized by [`raster`]
//!   (`render.renderer`, the default).
//! - [`raster`]: the scene's triangles projected and scan converted, shaded as the ray caster
//!   shades.
//! - [`nav`]: the navigable grid (5 cm), geodesic distances, shortest paths, moving in hops.
//! - [`sim_world`]: [`sim_world::SimWorld`], the embedded implementation of
//!   [`scope_core::world::World`].
//! - [`topdown`]: the top-down map image of a scene (rooms, labelled objects, navigable area).
//! - [`episodes`]: GOAT-Bench and A-EQA formats, loaders with the reference rules, and the
//!   GOAT-style and A-EQA-style generators that write those formats.
//! - [`gltf_io`]: export a scene to `.glb`, import triangle meshes with category metadata.
//! - [`hm3d_export`]: write a house as an HM3D v0.2 scene folder (RGB and semantic glb,
//!   `semantic.txt`, the navigable grid at the navmesh's path) for habitat-sim and its stand-in.
#![warn(missing_docs)]

pub mod episodes;
pub mod gltf_io;
pub mod hm3d_export;
pub mod nav;
pub mod raster;
pub mod raycast;
pub mod render;
pub mod scene;
pub mod shapes;
pub mod sim_world;
pub mod topdown;
