//! Resizing an RGB8 image to the wire's square size before it is encoded: separable, with the
//! area filter along an axis that shrinks (each output pixel the coverage-weighted mean of the
//! input pixels under it) and linear interpolation between pixel centres along an axis that
//! grows (the convention of OpenCV's `INTER_AREA`). Object crops (tens of pixels a side) are
//! the images that grow; image goals (512²) shrink.
//!
//! Weights are computed once per axis, and both passes run over rows, so a 360² output costs
//! about a millisecond where the image crate's per-pixel `thumbnail` cost several.

use scope_core::isa::Isa;

/// The input pixels one output pixel reads along an axis, with their weights (summing to 1).
#[derive(Clone, Debug)]
struct Taps {
    first: usize,
    weights: Vec<f32>,
}

/// Per output index `0..out`, its taps over `0..input` pixels (`input`, `out` ≥ 1).
fn axis(input: usize, out: usize) -> Vec<Taps> {
    let ratio = input as f64 / out as f64;
    (0..out)
        .map(|o| {
            if input > out {
                // Area: the output pixel covers [o·r, (o+1)·r) of the input.
                let (a, b) = (o as f64 * ratio, (o + 1) as f64 * ratio);
                let first = a.floor() as usize;
                let last = (b.ceil() as usize).min(input);
                let weights: Vec<f32> = (first..last)
                    .map(|i| ((b.min(i as f64 + 1.0) - a.max(i as f64)) / ratio) as f32)
                    .collect();
                Taps { first, weights }
            } else {
                // Linear: the output pixel's centre, in input pixel coordinates.
                let c = ((o as f64 + 0.5) * ratio - 0.5).clamp(0.0, (input - 1) as f64);
                let first = (c.floor() as usize).min(input - 1);
                let t = (c - first as f64) as f32;
                if first + 1 < input && t > 0.0 {
                    Taps {
                        first,
                        weights: vec![1.0 - t, t],
                    }
                } else {
                    Taps {
                        first,
                        weights: vec![1.0],
                    }
                }
            }
        })
        .collect()
}

/// `rgb` (`width · height · 3` bytes, row-major, `width`, `height` ≥ 1) resized to
/// `size × size` (≥ 1). The caller checks the buffer's length.
pub(crate) fn resize_rgb(rgb: &[u8], width: u32, height: u32, size: u32) -> Vec<u8> {
    let (w, h, s) = (width as usize, height as usize, size as usize);
    let (xs, ys) = (axis(w, s), axis(h, s));
    match Isa::detect() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Isa::detect` found AVX2, the only feature the function enables.
        Isa::Avx2 => unsafe { passes_avx2(rgb, w, h, &xs, &ys) },
        Isa::Portable => passes(rgb, w, h, &xs, &ys),
    }
}

/// [`passes`] compiled for AVX2 (8 lanes of `f32`, and rounding without a libm call).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn passes_avx2(rgb: &[u8], w: usize, h: usize, xs: &[Taps], ys: &[Taps]) -> Vec<u8> {
    passes(rgb, w, h, xs, ys)
}

/// The two passes over a `w × h` RGB8 image, to `xs.len()` columns and `ys.len()` rows.
#[inline(always)] // into each build
fn passes(rgb: &[u8], w: usize, h: usize, xs: &[Taps], ys: &[Taps]) -> Vec<u8> {
    let s = xs.len();
    // Horizontal pass: every input row to `s` columns (f32, 3 channels).
    let mut mid = vec![0f32; h * s * 3];
    for (row, out) in rgb.chunks_exact(w * 3).zip(mid.chunks_exact_mut(s * 3)) {
        for (t, px) in xs.iter().zip(out.chunks_exact_mut(3)) {
            let mut acc = [0f32; 3];
            for (k, &wt) in t.weights.iter().enumerate() {
                let i = (t.first + k) * 3;
                acc[0] += wt * f32::from(row[i]);
                acc[1] += wt * f32::from(row[i + 1]);
                acc[2] += wt * f32::from(row[i + 2]);
            }
            px.copy_from_slice(&acc);
        }
    }
    // Vertical pass: each output row mixes the pass's rows its taps name.
    let mut out = vec![0u8; s * s * 3];
    let mut acc = vec![0f32; s * 3];
    for (t, dst) in ys.iter().zip(out.chunks_exact_mut(s * 3)) {
        acc.fill(0.0);
        for (k, &wt) in t.weights.iter().enumerate() {
            let src = &mid[(t.first + k) * s * 3..(t.first + k + 1) * s * 3];
            for (a, &v) in acc.iter_mut().zip(src) {
                *a += wt * v;
            }
        }
        for (d, &a) in dst.iter_mut().zip(&acc) {
            *d = a.round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::resize_rgb;
    use proptest::prelude::*;

    fn noise(n: usize, seed: u64) -> Vec<u8> {
        let mut x = seed | 1;
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 24) as u8
            })
            .collect()
    }

    #[test]
    fn own_size_is_the_identity_and_integer_shrinks_average_blocks() {
        let rgb = noise(6 * 6 * 3, 7);
        assert_eq!(resize_rgb(&rgb, 6, 6, 6), rgb);
        let small = resize_rgb(&rgb, 6, 6, 3);
        for (oy, ox, c) in [(0, 0, 0), (1, 2, 1), (2, 1, 2)] {
            let sum: u32 = [(0, 0), (0, 1), (1, 0), (1, 1)]
                .iter()
                .map(|(dy, dx)| u32::from(rgb[((2 * oy + dy) * 6 + 2 * ox + dx) * 3 + c]))
                .sum();
            let mean = f64::from(sum) / 4.0;
            let got = f64::from(small[(oy * 3 + ox) * 3 + c]);
            assert!((got - mean).abs() <= 0.5 + 1e-9, "{got} vs {mean}");
        }
    }

    #[test]
    fn enlarging_interpolates_between_centres() {
        // Two pixels, 0 and 200, to four: centres at -0.25, 0.25, 0.75, 1.25 of the input.
        let rgb = [0, 0, 0, 200, 200, 200];
        let out = resize_rgb(&rgb, 2, 1, 4);
        let row: Vec<u8> = out[..12].iter().step_by(3).copied().collect();
        assert_eq!(row, vec![0, 50, 150, 200]);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// Any size to any size: a uniform image stays uniform, and every output value lies
        /// within the range of the input's values (both filters are convex combinations).
        #[test]
        fn uniform_stays_uniform_and_values_stay_in_range(
            w in 1u32..50, h in 1u32..50, s in 1u32..60, v in any::<u8>(), seed in any::<u64>(),
        ) {
            let n = (w * h * 3) as usize;
            let flat = vec![v; n];
            prop_assert!(resize_rgb(&flat, w, h, s).iter().all(|&x| x == v));
            let rgb = noise(n, seed);
            let (lo, hi) = (*rgb.iter().min().unwrap(), *rgb.iter().max().unwrap());
            let out = resize_rgb(&rgb, w, h, s);
            prop_assert_eq!(out.len(), (s * s * 3) as usize);
            prop_assert!(out.iter().all(|&x| x >= lo && x <= hi));
        }

        /// The area filter keeps the mean: shrinking by whole factors preserves each channel's
        /// mean to within rounding.
        #[test]
        fn area_shrink_keeps_the_mean(k in 1u32..5, s in 1u32..12, seed in any::<u64>()) {
            let w = s * k;
            let rgb = noise((w * w * 3) as usize, seed);
            let out = resize_rgb(&rgb, w, w, s);
            for c in 0..3 {
                let mean = |b: &[u8]| b.iter().skip(c).step_by(3).map(|&x| f64::from(x)).sum::<f64>()
                    / (b.len() / 3) as f64;
                prop_assert!((mean(&rgb) - mean(&out)).abs() <= 0.5 + 1e-9);
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// The AVX2 build (where the CPU has it) gives the portable build's bytes.
        #[test]
        fn both_builds_give_the_same_bytes(
            w in 1u32..80, h in 1u32..80, s in 1u32..90, seed in any::<u64>(),
        ) {
            let rgb = noise((w * h * 3) as usize, seed);
            let fast = resize_rgb(&rgb, w, h, s);
            let portable = scope_core::isa::Isa::portable_in(|| resize_rgb(&rgb, w, h, s));
            prop_assert_eq!(fast, portable);
        }
    }
}
