//! Shading, shared by both renderers: a surface's colour is its albedo × its material's texture
//! × (ambient + diffuse) under the configured directional light.
//!
//! [`Shading::surface`] works out what is fixed over a flat face (the lit albedo, the texture
//! table and axes); [`Surface::palette`] goes one step further and works out the face's 256
//! possible colours (one per quantised texel value), so the rasterizer, which keeps each flat
//! triangle's palette from view to view, pays a texel load and a palette load per pixel.
//! [`Shading::shade`] is the same arithmetic for one ray-cast hit.

use super::texture::{TextureBank, texel, texture_axes, to_byte};
use crate::raycast::Hit;
use crate::scene::Material;
use scope_core::config::RenderConfig;

/// The light and texture settings of a renderer, with the texture bank.
#[derive(Clone)]
pub(crate) struct Shading {
    /// Unit direction towards the light (habitat frame).
    light: [f32; 3],
    /// Ambient share of the light, in [0, 1].
    ambient: f32,
    /// The texture factor `max(0, 1 + strength · t)` of each quantised texel value `q`
    /// (`t = q / 127.5 − 1`).
    factor: [f32; 256],
    bank: &'static TextureBank,
}

impl std::fmt::Debug for Shading {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Shading")
            .field("light", &self.light)
            .field("ambient", &self.ambient)
            .finish_non_exhaustive()
    }
}

/// A flat surface's colours by quantised texel value (see [`Surface::palette`]).
pub(crate) type Palette = [u32; 256];

/// A flat piece of surface as seen in one view: what its pixels' colours are made of.
#[derive(Clone, Copy)]
pub(crate) struct Surface<'a> {
    /// Albedo × light, per channel (0–255 scale).
    lit: [f32; 3],
    /// The material's texture table.
    table: &'a [u8],
    /// The world axes the texture runs along.
    axes: (usize, usize),
    factor: &'a [f32; 256],
}

impl Shading {
    /// The shading of `cfg` (a light direction of zero length or not finite lights from above).
    pub(crate) fn new(cfg: &RenderConfig) -> Self {
        let l = cfg.light_dir;
        let n = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
        let light = if n > 1e-6 && n.is_finite() {
            [l[0] / n, l[1] / n, l[2] / n]
        } else {
            [0.0, 1.0, 0.0]
        };
        let strength = cfg.texture_strength;
        let factor = std::array::from_fn(|q| (1.0 + strength * (q as f32 / 127.5 - 1.0)).max(0.0));
        Self {
            light,
            ambient: cfg.ambient,
            factor,
            bank: TextureBank::get(),
        }
    }

    /// The surface of albedo `rgb` and `material` whose normal, turned towards the camera, is
    /// `n` (unit, habitat frame).
    #[inline]
    pub(crate) fn surface(&self, rgb: [u8; 3], material: Material, n: [f32; 3]) -> Surface<'_> {
        let l = self.light;
        let lambert = (n[0] * l[0] + n[1] * l[1] + n[2] * l[2]).max(0.0);
        let light = self.ambient + (1.0 - self.ambient) * lambert;
        Surface {
            lit: rgb.map(|c| c as f32 * light),
            table: self.bank.table(material),
            axes: texture_axes(n),
            factor: &self.factor,
        }
    }

    /// The colour of a ray-cast hit.
    #[inline]
    pub(crate) fn shade(&self, hit: &Hit) -> [u8; 3] {
        self.surface(hit.rgb, hit.material, hit.normal).color(
            hit.point[0],
            hit.point[1],
            hit.point[2],
        )
    }
}

impl Surface<'_> {
    /// The world axes (indices into a point) the texture is read along.
    #[inline]
    pub(crate) fn axes(&self) -> (usize, usize) {
        self.axes
    }

    /// The colour at the surface point whose texture coordinates are `(a, b)` (metres).
    #[inline]
    pub(crate) fn color_ab(&self, a: f32, b: f32) -> [u8; 3] {
        self.color_at(texel(a, b))
    }

    /// The colour of texel `t` (an index from [`texel`]).
    #[inline]
    pub(crate) fn color_at(&self, t: usize) -> [u8; 3] {
        self.color_of(self.table[t & (self.table.len() - 1)])
    }

    /// The colour of a texel whose quantised value is `q`.
    #[inline]
    fn color_of(&self, q: u8) -> [u8; 3] {
        let f = self.factor[q as usize];
        self.lit.map(|c| to_byte(c * f))
    }

    /// The material's texture table ([`TEXELS`](super::texture::TEXELS)² quantised texel
    /// values, indexed by [`texel`]).
    #[inline]
    pub(crate) fn table(&self) -> &[u8] {
        self.table
    }

    /// The surface's colour for every quantised texel value `q`, packed as
    /// `r | g << 8 | b << 16`: entry `table()[t]` is [`Surface::color_at`]`(t)`.
    pub(crate) fn palette(&self) -> Box<Palette> {
        Box::new(std::array::from_fn(|q| {
            let [r, g, b] = self.color_of(q as u8);
            u32::from_le_bytes([r, g, b, 0])
        }))
    }

    /// The colour at world point `(x, y, z)` (metres, habitat frame).
    #[inline]
    pub(crate) fn color(&self, x: f32, y: f32, z: f32) -> [u8; 3] {
        let p = [x, y, z];
        self.color_ab(p[self.axes.0], p[self.axes.1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A palette entry is the colour [`Surface::color_at`] gives every texel of that value,
    /// for every material, a lit and an unlit side, and every texel of a row of the table.
    #[test]
    fn a_palette_holds_the_colour_of_every_texel_value() {
        let shading = Shading::new(&RenderConfig::default());
        for &material in Material::ALL.iter() {
            for n in [[0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.6, 0.0, 0.8]] {
                let s = shading.surface([200, 120, 37], material, n);
                let palette = s.palette();
                for t in (0..s.table().len()).step_by(97) {
                    let [r, g, b, pad] = palette[s.table()[t] as usize].to_le_bytes();
                    assert_eq!([r, g, b], s.color_at(t), "{material:?}, texel {t}");
                    assert_eq!(pad, 0);
                }
            }
        }
    }
}
