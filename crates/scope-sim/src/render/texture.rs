//! The procedural textures and the shading arithmetic: value noise, the per-material texture
//! modulation, and rounding without libm calls.

use crate::scene::Material;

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

/// Smooth 2-D value noise in [0, 1] (lattice spacing 1).
#[inline]
fn vnoise(x: f32, y: f32) -> f32 {
    let ((fx, i), (fy, j)) = (floor_i(x), floor_i(y));
    let (tx, ty) = (x - fx, y - fy);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let a = hash2(i, j);
    let b = hash2(i + 1, j);
    let c = hash2(i, j + 1);
    let d = hash2(i + 1, j + 1);
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

/// Two octaves of value noise in [0, 1].
#[inline]
fn fbm(x: f32, y: f32) -> f32 {
    (vnoise(x, y) * 2.0 + vnoise(x * 2.03 + 17.1, y * 2.03 - 5.3)) / 3.0
}

/// The procedural texture of a material at world point `p` with normal `n`: a modulation in
/// about [−1, 1] (scaled by [`RenderConfig::texture_strength`]). The 2-D texture coordinates are
/// the two world axes across the face's dominant normal axis, in metres.
#[inline]
pub(super) fn texture(material: Material, p: [f32; 3], n: [f32; 3]) -> f32 {
    let (ax, ay, az) = (n[0].abs(), n[1].abs(), n[2].abs());
    // (a, b): a runs horizontally where possible; b is vertical on walls.
    let (a, b) = if ay >= ax && ay >= az {
        (p[0], p[2])
    } else if ax >= az {
        (p[2], p[1])
    } else {
        (p[0], p[1])
    };
    let t = match material {
        Material::Wood => {
            let g = b * 22.0 + 3.0 * fbm(a * 1.3, b * 4.0);
            let stripe = 0.5 + 0.5 * (g * std::f32::consts::TAU).sin();
            0.6 - 1.3 * stripe * stripe + 0.5 * (vnoise(a * 60.0, b * 300.0) - 0.5)
        }
        Material::Tile => {
            let s = 0.3;
            let (ca, cb) = ((a / s).floor(), (b / s).floor());
            let (fa, fb) = (a / s - ca, b / s - cb);
            if fa < 0.035 || fb < 0.035 {
                -1.0
            } else {
                let checker = if (ca as i32 + cb as i32).rem_euclid(2) == 0 {
                    0.45
                } else {
                    -0.35
                };
                checker + 0.4 * (vnoise(a * 12.0, b * 12.0) - 0.5)
            }
        }
        Material::Fabric => {
            let weave = (a * 700.0).sin() * (b * 700.0).sin();
            0.35 * weave + 1.2 * (fbm(a * 25.0, b * 25.0) - 0.5)
        }
        Material::Carpet => {
            1.5 * (vnoise(a * 110.0, b * 110.0) - 0.5) + 0.8 * (vnoise(a * 6.0, b * 6.0) - 0.5)
        }
        Material::Stone => {
            let v = ((a * 1.3 + b * 0.9 + 3.0 * fbm(a * 1.4, b * 1.4)) * 5.0)
                .sin()
                .abs();
            let vein = 1.0 - (v / 0.12).min(1.0);
            0.25 - 1.4 * vein + 0.4 * (vnoise(a * 20.0, b * 20.0) - 0.5)
        }
        Material::Plaster => {
            0.7 * (fbm(a * 3.0, b * 3.0) - 0.5) + 0.35 * (vnoise(a * 60.0, b * 60.0) - 0.5)
        }
        Material::Metal => {
            0.5 * (vnoise(a * 4.0, b * 400.0) - 0.5) + 0.3 * (vnoise(a * 2.0, b * 2.0) - 0.5)
        }
        Material::Leather => {
            1.0 * (fbm(a * 30.0, b * 30.0) - 0.5) + 0.3 * (vnoise(a * 3.0, b * 3.0) - 0.5)
        }
        Material::Ceramic => {
            let s = 0.15;
            let (fa, fb) = ((a / s).fract().abs(), (b / s).fract().abs());
            if fa < 0.04 || fb < 0.04 {
                -0.6
            } else {
                0.4 * (vnoise(a * 8.0, b * 8.0) - 0.5)
            }
        }
        Material::Glass => {
            // Soft diagonal streaks, like reflections.
            0.5 * ((a + b) * 6.0 + 2.0 * vnoise(a * 2.0, b * 2.0)).sin()
        }
        Material::Plastic => 0.4 * (vnoise(a * 10.0, b * 10.0) - 0.5),
        Material::Paper => 0.9 * (vnoise(a * 8.0, b * 150.0) - 0.5),
    };
    t.clamp(-1.0, 1.0)
}
