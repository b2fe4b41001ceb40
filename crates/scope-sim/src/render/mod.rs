//! The renderer: RGB, planar depth and instance ids from any camera pose.
//!
//! With `render.renderer = "raster"` the views are rasterized ([`crate::raster`], the same
//! channels and the same shading from the scene's triangles); otherwise, as described here,
//! [`Renderer::render`] casts one ray through the centre of every pixel
//! ([`PinholeIntrinsics::ray_dir`], camera looking along its −z, x right, y up) into a
//! [`RayWorld`] and writes three channels straight into the caller's buffers (later those are
//! shared-memory samples, so there is no intermediate frame and no per-pixel allocation); rows
//! are rendered in parallel with rayon.
//!
//! - **RGB**: albedo × a procedural texture chosen by the material (wood grain, tile checker
//!   with grout, fabric weave, carpet noise, stone veins, plaster mottling, brushed metal...),
//!   read from the world hit point in a table precomputed once per process (the patterns repeat
//!   every 2 m; `texture.rs`) × Lambert shading with the configured directional light plus
//!   ambient ([`RenderConfig`]; `shading.rs`, shared with the rasterizer). No surface is a flat
//!   fill.
//! - **Depth**: planar depth in metres, the distance along the camera's −z axis (not along the
//!   ray), as Habitat's depth sensor reports it; [`RenderConfig::miss_depth_m`] where nothing is
//!   hit within [`RenderConfig::max_range_m`]. Camera rays are cast with direction `R·(x, y, −1)`,
//!   so the time of impact is the planar depth itself.
//! - **Instance**: the [`InstanceId`](scope_core::ids::InstanceId) of the surface, 0 on a miss.
//!
//! The `save_*_png` helpers write frames for people to look at (fast PNG compression).

use crate::raster::{Rasterizer, View};
use crate::raycast::RayWorld;
use crate::scene::SceneSpec;
use crate::shapes::scene_parts;
use rayon::prelude::*;
use scope_core::camera::PinholeIntrinsics;
use scope_core::config::{RenderConfig, RendererKind};
use scope_core::frame::Pose;
use scope_core::world::{FrameBuffers, WorldError};

/// Errors rendering or saving a frame.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// A buffer that does not fit the image size.
    #[error(transparent)]
    Buffer(#[from] WorldError),
    /// An image with no pixels.
    #[error("image size {width}x{height} is empty: width and height must be at least 1 pixel")]
    ZeroSize {
        /// Width (pixels).
        width: u32,
        /// Height (pixels).
        height: u32,
    },
    /// A camera pose with a non-finite component.
    #[error("camera pose is not finite: {0}")]
    BadPose(String),
    /// A frame that could not be written as an image.
    #[error("{path}: {message}")]
    Image {
        /// The file.
        path: String,
        /// What failed.
        message: String,
    },
}

/// Renders views of a [`RayWorld`] (see the module docs), by ray casting or, with
/// `render.renderer = "raster"`, with the [`Rasterizer`] over the same scene. Shared between
/// threads.
#[derive(Debug, Clone)]
pub struct Renderer {
    world: RayWorld,
    raster: Option<Rasterizer>,
    cfg: RenderConfig,
    shading: Shading,
}

impl Renderer {
    /// A renderer of a whole scene, with the renderer and shading of `cfg`.
    pub fn new(scene: &SceneSpec, cfg: &RenderConfig) -> Self {
        let mut r = Self::from_world(RayWorld::from_scene(scene), cfg);
        if cfg.renderer == RendererKind::Raster {
            r.raster = Some(Rasterizer::from_parts(&scene_parts(scene), cfg));
        }
        r
    }

    /// A ray-casting renderer of an existing world (e.g. one with imported meshes), whatever
    /// `cfg.renderer` says: the rasterizer is built from a scene's parts.
    pub fn from_world(world: RayWorld, cfg: &RenderConfig) -> Self {
        Self {
            world,
            raster: None,
            cfg: cfg.clone(),
            shading: Shading::new(cfg),
        }
    }

    /// Whether views are rasterized (else ray cast).
    pub fn rasterizes(&self) -> bool {
        self.raster.is_some()
    }

    /// The world rays are cast into.
    pub fn world(&self) -> &RayWorld {
        &self.world
    }

    /// The shading configuration.
    pub fn config(&self) -> &RenderConfig {
        &self.cfg
    }

    /// Renders the view of a camera at `world_from_camera` (habitat frame, looking along its −z)
    /// with intrinsics `k` into `out` (row-major, top row first): RGB bytes, planar depth
    /// (metres) and instance ids.
    ///
    /// # Errors
    /// [`RenderError::ZeroSize`] for an empty image, [`RenderError::Buffer`] when a buffer does
    /// not hold `width × height` pixels, [`RenderError::BadPose`] for a non-finite pose. Buffers
    /// are untouched on error.
    pub fn render(
        &self,
        world_from_camera: &Pose,
        k: &PinholeIntrinsics,
        out: FrameBuffers<'_>,
    ) -> Result<(), RenderError> {
        if k.width == 0 || k.height == 0 {
            return Err(RenderError::ZeroSize {
                width: k.width,
                height: k.height,
            });
        }
        out.check(k)?;
        let m = world_from_camera.rotation.to_rotation_matrix();
        let m = m.matrix();
        let t = world_from_camera.translation.vector;
        let origin = [t.x, t.y, t.z];
        if !origin.iter().chain(m.iter()).all(|v| v.is_finite()) {
            return Err(RenderError::BadPose(format!("{world_from_camera}")));
        }
        let rot = [
            [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
            [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
            [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
        ];
        if let Some(raster) = &self.raster {
            let view = View {
                origin,
                rot: &rot,
                k,
                max_range_m: self.cfg.max_range_m,
                miss_depth_m: self.cfg.miss_depth_m,
            };
            raster.render(&view, out);
            return Ok(());
        }
        let w = k.width as usize;
        let FrameBuffers {
            rgb,
            depth_m,
            instance,
        } = out;
        rgb.par_chunks_mut(3 * w)
            .zip(depth_m.par_chunks_mut(w))
            .zip(instance.par_chunks_mut(w))
            .enumerate()
            .for_each(|(v, ((rgb_row, depth_row), inst_row))| {
                self.render_row(origin, &rot, k, v as u32, rgb_row, depth_row, inst_row);
            });
        Ok(())
    }

    /// Renders row `v` into the three row slices.
    #[allow(clippy::too_many_arguments)] // one row's inputs and its three output slices
    #[inline]
    fn render_row(
        &self,
        origin: [f32; 3],
        rot: &[[f32; 3]; 3],
        k: &PinholeIntrinsics,
        v: u32,
        rgb_row: &mut [u8],
        depth_row: &mut [f32],
        inst_row: &mut [u32],
    ) {
        let max = self.cfg.max_range_m;
        // dir = R·(x, y, −1) = x·R[:,0] + (y·R[:,1] − R[:,2]): the second part is fixed per row.
        let y = k.ray_dir(0, v).y;
        let row = [0, 1, 2].map(|i| rot[i][1] * y - rot[i][2]);
        let col = [rot[0][0], rot[1][0], rot[2][0]];
        for (u, ((px, d), id)) in rgb_row
            .chunks_exact_mut(3)
            .zip(depth_row.iter_mut())
            .zip(inst_row.iter_mut())
            .enumerate()
        {
            let x = (u as f32 + 0.5 - k.cx) / k.fx;
            let dir = [
                col[0] * x + row[0],
                col[1] * x + row[1],
                col[2] * x + row[2],
            ];
            match self.world.cast(origin, dir, max) {
                Some(hit) => {
                    *d = hit.toi;
                    *id = hit.instance.0;
                    px.copy_from_slice(&self.shading.shade(&hit));
                }
                None => {
                    *d = self.cfg.miss_depth_m;
                    *id = 0;
                    px.copy_from_slice(&[0, 0, 0]);
                }
            }
        }
    }
}

mod png;
mod shading;
mod texture;

pub use png::{instance_color, save_depth_png, save_instance_png, save_rgb_png};
pub(crate) use shading::{Palette, Shading};
pub(crate) use texture::texel;

#[cfg(test)]
pub(crate) mod tests;
