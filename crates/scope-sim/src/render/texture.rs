//! The procedural textures and the shading arithmetic: periodic value noise, the per-material
//! texture patterns, the bank of precomputed texture tables both renderers read, and rounding
//! without libm calls.
//!
//! A material's texture is a pattern over two world axes (metres) that repeats every
//! [`PERIOD_M`] in each: its noise lattices and stripes have a whole number of periods in that
//! span, so the pattern tiles without a seam. The pattern is evaluated once per process into a
//! table of [`TEXELS`]² quantised texels per material (at texel centres, [`TEXEL_M`] apart), and
//! shading reads the nearest texel: one load instead of several noise evaluations and sines per
//! pixel.

use crate::scene::Material;
use std::f32::consts::{PI, TAU};
use std::sync::OnceLock;

/// The span (metres) after which every texture repeats, in both texture axes.
pub const PERIOD_M: f32 = 2.0;
/// Texels per period and texture axis (a power of two).
pub const TEXELS: usize = 512;
/// The side of one texel (metres).
pub const TEXEL_M: f32 = PERIOD_M / TEXELS as f32;
/// How many materials there are (the tables' count).
const MATERIALS: usize = Material::ALL.len();

/// `x.round().clamp(0.0, 255.0) as u8` for `x ≥ 0`, without a libm call.
#[inline]
pub(super) fn round_u8(x: f32) -> u8 {
    let x = x.min(255.0);
    let t = x as u32;
    let r = if x - t as f32 >= 0.5 { t + 1 } else { t };
    r.min(255) as u8
}

/// `(x.floor(), x.floor() as i32)` without a libm call (identical results: beyond 2²³ every
/// float is already an integer).
#[inline]
pub(super) fn floor_i(x: f32) -> (f32, i32) {
    if x.abs() >= 8_388_608.0 || x.is_nan() {
        let f = x.floor();
        return (f, f as i32);
    }
    let t = x as i32;
    let t = if (t as f32) > x { t - 1 } else { t };
    (t as f32, t)
}

/// A 32-bit integer hash of a lattice point mapped to [0, 1).
#[inline]
fn hash2(i: i32, j: i32) -> f32 {
    let mut h = (i as u32).wrapping_mul(0x8da6_b343) ^ (j as u32).wrapping_mul(0xd816_3841);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297a_2d39);
    h ^= h >> 15;
    (h >> 8) as f32 / 16_777_216.0
}

/// Smooth 2-D value noise in [0, 1] of texture point `(a, b)` (metres) on a lattice of
/// `per_m = (along a, along b)` points per metre, shifted by `shift` lattice units. Lattice
/// indices wrap every period, so the noise repeats every [`PERIOD_M`] when `per_m · PERIOD_M`
/// are whole numbers (every caller's are).
#[inline]
fn vnoise(a: f32, b: f32, per_m: (f32, f32), shift: (f32, f32)) -> f32 {
    let n = (
        (per_m.0 * PERIOD_M).round() as i32,
        (per_m.1 * PERIOD_M).round() as i32,
    );
    let (x, y) = (a * per_m.0 + shift.0, b * per_m.1 + shift.1);
    let ((fx, i), (fy, j)) = (floor_i(x), floor_i(y));
    let (tx, ty) = (x - fx, y - fy);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let at = |di: i32, dj: i32| hash2((i + di).rem_euclid(n.0), (j + dj).rem_euclid(n.1));
    let top = at(0, 0) + (at(1, 0) - at(0, 0)) * sx;
    let bottom = at(0, 1) + (at(1, 1) - at(0, 1)) * sx;
    top + (bottom - top) * sy
}

/// Two octaves of value noise in [0, 1] (the second at twice the lattice density).
#[inline]
fn fbm(a: f32, b: f32, per_m: (f32, f32)) -> f32 {
    let fine = (per_m.0 * 2.0, per_m.1 * 2.0);
    (vnoise(a, b, per_m, (0.0, 0.0)) * 2.0 + vnoise(a, b, fine, (17.1, -5.3))) / 3.0
}

/// Centred value noise (in [−0.5, 0.5]) with the same density along both axes.
#[inline]
fn noise(a: f32, b: f32, per_m: f32) -> f32 {
    vnoise(a, b, (per_m, per_m), (0.0, 0.0)) - 0.5
}

/// The angular frequency (radians per metre) of a sine with `n` whole periods in
/// [`PERIOD_M`].
#[inline]
fn periods(n: f32) -> f32 {
    TAU * n / PERIOD_M
}

/// The pattern of `material` at texture point `(a, b)` (metres; `a` runs horizontally where
/// possible, `b` is vertical on walls): a modulation in [−1, 1], repeating every [`PERIOD_M`].
fn pattern(material: Material, a: f32, b: f32) -> f32 {
    let t = match material {
        Material::Wood => {
            // Grain along a: 22 stripes per metre, bent by noise.
            let g = b * 22.0 + 3.0 * fbm(a, b, (1.5, 4.0));
            let stripe = 0.5 + 0.5 * (g * TAU).sin();
            0.6 - 1.3 * stripe * stripe + 0.5 * vnoise(a, b, (60.0, 128.0), (0.0, 0.0)) - 0.25
        }
        Material::Tile => {
            // 25 cm tiles, 9 mm grout lines, a faint checker.
            let s = 0.25;
            let ((ca, ia), (cb, ib)) = (floor_i(a / s), floor_i(b / s));
            let (fa, fb) = (a / s - ca, b / s - cb);
            if fa < 0.035 || fb < 0.035 {
                -1.0
            } else {
                let checker = if (ia + ib).rem_euclid(2) == 0 {
                    0.45
                } else {
                    -0.35
                };
                checker + 0.4 * noise(a, b, 12.0)
            }
        }
        Material::Fabric => {
            let w = periods(111.0); // a 1.8 cm weave
            let weave = (a * w).sin() * (b * w).sin();
            0.35 * weave + 1.2 * (fbm(a, b, (25.0, 25.0)) - 0.5)
        }
        Material::Carpet => 1.5 * noise(a, b, 110.0) + 0.8 * noise(a, b, 6.0),
        Material::Stone => {
            // |sin| repeats every π: 4 and 3 half-periods per period along a and b.
            let (ka, kb) = (PI * 4.0 / PERIOD_M, PI * 3.0 / PERIOD_M);
            let v = (a * ka + b * kb + 15.0 * fbm(a, b, (1.5, 1.5))).sin().abs();
            let vein = 1.0 - (v / 0.12).min(1.0);
            0.25 - 1.4 * vein + 0.4 * noise(a, b, 20.0)
        }
        Material::Plaster => 0.7 * (fbm(a, b, (3.0, 3.0)) - 0.5) + 0.35 * noise(a, b, 60.0),
        Material::Metal => {
            0.5 * (vnoise(a, b, (4.0, 128.0), (0.0, 0.0)) - 0.5) + 0.3 * noise(a, b, 2.0)
        }
        Material::Leather => 1.0 * (fbm(a, b, (30.0, 30.0)) - 0.5) + 0.3 * noise(a, b, 3.0),
        Material::Ceramic => {
            // 12.5 cm tiles with 5 mm joints.
            let s = 0.125;
            let (fa, fb) = (a / s - floor_i(a / s).0, b / s - floor_i(b / s).0);
            if fa < 0.04 || fb < 0.04 {
                -0.6
            } else {
                0.4 * noise(a, b, 8.0)
            }
        }
        Material::Glass => {
            // Soft diagonal streaks, like reflections.
            0.5 * ((a + b) * periods(2.0) + 2.0 * vnoise(a, b, (2.0, 2.0), (0.0, 0.0))).sin()
        }
        Material::Plastic => 0.4 * noise(a, b, 10.0),
        Material::Paper => 0.9 * (vnoise(a, b, (8.0, 150.0), (0.0, 0.0)) - 0.5),
    };
    t.clamp(-1.0, 1.0)
}

/// Every material's pattern, sampled at texel centres and quantised to bytes
/// (`t = q / 127.5 − 1`): [`TEXELS`]² bytes per material, row `b`, column `a`.
pub(super) struct TextureBank {
    tables: Vec<Vec<u8>>,
}

impl TextureBank {
    /// The process's bank, built on first use (about 3 MB). The tables are filled on plain
    /// scoped threads, one per material, not on rayon: a rayon thread waiting for its tasks may
    /// run an unrelated one, and if that one built a renderer it would re-enter this
    /// initialisation on the same thread and deadlock.
    pub(super) fn get() -> &'static TextureBank {
        static BANK: OnceLock<TextureBank> = OnceLock::new();
        BANK.get_or_init(|| {
            let tables = std::thread::scope(|scope| {
                let workers: Vec<_> = (0..MATERIALS)
                    .map(|m| scope.spawn(move || table_of(material_of(m))))
                    .collect();
                workers
                    .into_iter()
                    .map(|w| w.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
                    .collect()
            });
            TextureBank { tables }
        })
    }

    /// The table of `material` ([`TEXELS`]² bytes, row-major in `b`).
    #[inline]
    pub(super) fn table(&self, material: Material) -> &[u8] {
        &self.tables[material as usize]
    }
}

/// The table of one material: its pattern at texel centres, quantised to bytes.
fn table_of(material: Material) -> Vec<u8> {
    let mut table = vec![0u8; TEXELS * TEXELS];
    for (j, row) in table.chunks_exact_mut(TEXELS).enumerate() {
        let b = j as f32 * TEXEL_M;
        for (i, q) in row.iter_mut().enumerate() {
            let a = i as f32 * TEXEL_M;
            *q = round_u8((pattern(material, a, b) + 1.0) * 127.5);
        }
    }
    table
}

/// The material with table index `m` (the declaration order of [`Material`]).
fn material_of(m: usize) -> Material {
    Material::ALL[m % MATERIALS]
}

/// `1.5 · 2²³`: added to a float of magnitude below 2²², it leaves the nearest integer in the low
/// bits of the sum's mantissa (two's complement for negative values), so `(x + MAGIC).to_bits()`
/// rounds without a conversion instruction (and a loop of it vectorises).
const MAGIC: f32 = 12_582_912.0;

/// The index into a texture table of the texel nearest to texture point `(a, b)` (metres,
/// within ±16 km; outside, some valid index): texel `(i, j)` covers
/// `[(i − ½)·TEXEL_M, (i + ½)·TEXEL_M)` modulo the period, and likewise along `b`.
#[inline]
pub(crate) fn texel(a: f32, b: f32) -> usize {
    const MASK: u32 = TEXELS as u32 - 1;
    const ROW_BITS: u32 = TEXELS.trailing_zeros();
    let per_m = TEXELS as f32 / PERIOD_M;
    let i = (a * per_m + MAGIC).to_bits() & MASK;
    let j = (b * per_m + MAGIC).to_bits() & MASK;
    ((j << ROW_BITS) | i) as usize
}

/// `x` (at least 0) rounded to the nearest byte value, 255 at most, without a conversion
/// instruction (see [`MAGIC`]).
#[inline]
pub(super) fn to_byte(x: f32) -> u8 {
    (x.min(255.0) + MAGIC).to_bits() as u8
}

/// Which two world axes (`(a, b)` indices into a point) a surface with normal `n` is textured
/// along: the two across its dominant normal axis, `a` horizontal where possible.
#[inline]
pub(super) fn texture_axes(n: [f32; 3]) -> (usize, usize) {
    let (ax, ay, az) = (n[0].abs(), n[1].abs(), n[2].abs());
    if ay >= ax && ay >= az {
        (0, 2)
    } else if ax >= az {
        (2, 1)
    } else {
        (0, 1)
    }
}

/// The texture of `material` at world point `p` (metres, habitat frame) on a surface with
/// normal `n`: the modulation in [−1, 1] of its nearest texel (scaled by
/// [`RenderConfig::texture_strength`](scope_core::config::RenderConfig) when shading).
#[cfg(test)]
pub(crate) fn texture(material: Material, p: [f32; 3], n: [f32; 3]) -> f32 {
    let (ia, ib) = texture_axes(n);
    let q = TextureBank::get().table(material)[texel(p[ia], p[ib])];
    q as f32 / 127.5 - 1.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn material_indices_follow_the_declaration_order() {
        for m in 0..MATERIALS {
            assert_eq!(material_of(m) as usize, m);
        }
    }

    #[test]
    fn every_pattern_tiles_without_a_seam() {
        // Across the period boundary the pattern continues as it does inside the period: the
        // step from just below PERIOD_M to just above it is no larger than steps elsewhere.
        for m in 0..MATERIALS {
            let material = material_of(m);
            for k in 0..40 {
                let b = 0.0137 + k as f32 * 0.049;
                let a = 0.31 + k as f32 * 0.023;
                for (x, y) in [(a, b), (b, a)] {
                    let here = pattern(material, x, y);
                    let there = pattern(material, x + PERIOD_M, y);
                    let above = pattern(material, x, y + PERIOD_M);
                    assert!(
                        (here - there).abs() < 1e-3 && (here - above).abs() < 1e-3,
                        "{material:?} at ({x}, {y}): {here} vs {there} / {above}"
                    );
                }
            }
        }
    }

    proptest::proptest! {
        /// The conversion-free rounding agrees with rounding half to even, saturating at 255.
        #[test]
        fn to_byte_rounds_to_the_nearest_byte(x in 0.0f32..400.0) {
            proptest::prop_assert_eq!(to_byte(x), x.min(255.0).round_ties_even() as u8);
        }

        /// The texel of a point is its nearest texel centre, modulo the period.
        #[test]
        fn texel_is_the_nearest_centre(a in -900.0f32..900.0, b in -900.0f32..900.0) {
            let per_m = TEXELS as f32 / PERIOD_M;
            let n = TEXELS as i64;
            let i = ((a * per_m).round_ties_even() as i64).rem_euclid(n) as usize;
            let j = ((b * per_m).round_ties_even() as i64).rem_euclid(n) as usize;
            proptest::prop_assert_eq!(texel(a, b), j * TEXELS + i);
        }
    }

    #[test]
    fn a_texel_is_found_for_any_point_and_wraps_with_the_period() {
        for &(a, b) in &[(0.0, 0.0), (-0.001, 0.5), (1.999, -7.3), (123.4, -56.7)] {
            let t = texel(a, b);
            assert!(t < TEXELS * TEXELS);
            assert_eq!(t, texel(a + PERIOD_M, b - PERIOD_M));
        }
        assert_eq!(texel(0.4 * TEXEL_M, 1.4 * TEXEL_M), TEXELS);
        assert_eq!(texel(-0.4 * TEXEL_M, 0.0), 0);
        assert_eq!(texel(-0.6 * TEXEL_M, 0.0), TEXELS - 1);
    }
}
