//! Downscaling frames to the VLM resolution, the only size at which snapshot images are kept.

use crate::error::MapError;
use image::RgbImage;
use scope_core::isa::Isa;

/// Downscales a colour frame (`channels` bytes per pixel, row-major: 3 for RGB, 4 for RGBA
/// whose alpha is ignored) to a `size × size` RGB image with a box filter (each output pixel
/// averages the input pixels it covers).
///
/// # Errors
/// [`MapError::BufferSize`] when `rgb` does not hold `width · height · channels` bytes or
/// `channels` is neither 3 nor 4, [`MapError::Image`] for an empty image or size.
pub fn downscale_rgb(
    rgb: &[u8],
    channels: usize,
    width: u32,
    height: u32,
    size: u32,
) -> Result<RgbImage, MapError> {
    check_input(rgb, channels, width, height, size)?;
    let mut out = RgbImage::new(size, size);
    filter_into(rgb, channels, width, height, size, &mut out);
    Ok(out)
}

/// [`downscale_rgb`] into `out`, the caller's `size · size · 3` bytes of RGB (row-major), for
/// a caller that keeps the picture in a buffer of its own (no second copy of it is made).
///
/// # Errors
/// As [`downscale_rgb`], and [`MapError::BufferSize`] (channel `out`) when `out` does not hold
/// `size · size · 3` bytes.
pub fn downscale_rgb_into(
    rgb: &[u8],
    channels: usize,
    width: u32,
    height: u32,
    size: u32,
    out: &mut [u8],
) -> Result<(), MapError> {
    check_input(rgb, channels, width, height, size)?;
    let expected = size as usize * size as usize * 3;
    if out.len() != expected {
        return Err(MapError::BufferSize {
            channel: "out",
            width: size,
            height: size,
            expected,
            got: out.len(),
        });
    }
    filter_into(rgb, channels, width, height, size, out);
    Ok(())
}

/// The checks of [`downscale_rgb`] on its input.
fn check_input(
    rgb: &[u8],
    channels: usize,
    width: u32,
    height: u32,
    size: u32,
) -> Result<(), MapError> {
    let n = width as usize * height as usize * channels;
    if rgb.len() != n || !matches!(channels, 3 | 4) {
        return Err(MapError::BufferSize {
            channel: "rgb",
            width,
            height,
            expected: width as usize * height as usize * 3,
            got: rgb.len(),
        });
    }
    if width == 0 || height == 0 || size == 0 {
        return Err(MapError::Image(format!(
            "cannot resize a {width}x{height} image to {size}x{size}"
        )));
    }
    Ok(())
}

/// The box filter of a checked input into `buf` (`size · size · 3` bytes).
fn filter_into(rgb: &[u8], channels: usize, width: u32, height: u32, size: u32, buf: &mut [u8]) {
    let (w, h) = (width as usize, height as usize);
    let s = size as usize;
    // Output column `ox` covers input columns [ox·w/s, max((ox+1)·w/s, that + 1)), rows alike.
    let span = |o: usize, n: usize| {
        let a = o * n / s;
        (a, ((o + 1) * n / s).max(a + 1).min(n))
    };
    let xs: Vec<(usize, usize)> = (0..s).map(|ox| span(ox, w)).collect();
    let ys: Vec<(usize, usize)> = (0..s).map(|oy| span(oy, h)).collect();
    let frame = Frame { rgb, channels, w };
    // A span holds at most h / s + 1 rows; 257 rows of 255 fit 16 bits, twice the lanes.
    let narrow = h / s < 257;
    match Isa::detect() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Isa::detect` found AVX2, the only feature the function enables.
        Isa::Avx2 => unsafe { box_filter_avx2(&frame, &xs, &ys, buf, narrow) },
        Isa::Portable => box_filter(&frame, &xs, &ys, buf, narrow),
    }
}

/// An input frame: `channels` bytes per pixel, rows of `w` pixels.
struct Frame<'a> {
    rgb: &'a [u8],
    channels: usize,
    w: usize,
}

/// [`box_filter`] compiled for AVX2 (16 lanes of `u16` where SSE2 has 8).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn box_filter_avx2(
    f: &Frame<'_>,
    xs: &[(usize, usize)],
    ys: &[(usize, usize)],
    buf: &mut [u8],
    narrow: bool,
) {
    box_filter(f, xs, ys, buf, narrow);
}

/// The box filter with 16-bit column sums when `narrow` (a span's rows of 255 fit), else 32.
#[inline(always)] // into each build
fn box_filter(
    f: &Frame<'_>,
    xs: &[(usize, usize)],
    ys: &[(usize, usize)],
    buf: &mut [u8],
    narrow: bool,
) {
    if narrow {
        box_rows::<u16>(f, xs, ys, buf);
    } else {
        box_rows::<u32>(f, xs, ys, buf);
    }
}

/// The box filter, output row by output row: its input rows (`ys`) are summed into column sums
/// of type `T` (one flat, vectorised add per input row; `T` must hold a span's rows of 255),
/// then each output pixel adds the columns of its span (`xs`). When enlarging, spans overlap
/// and an output row whose span equals the previous one's is a copy of it; when every span is
/// also one column and one row, the row is gathered from its input row with no sums at all.
#[inline(always)] // into each build
fn box_rows<T>(f: &Frame<'_>, xs: &[(usize, usize)], ys: &[(usize, usize)], buf: &mut [u8])
where
    T: Copy + Default + From<u8> + Into<u32> + std::ops::AddAssign,
{
    let s = xs.len();
    let row_bytes = f.w * f.channels;
    let mut col = vec![T::default(); row_bytes];
    let mut prev: Option<(usize, usize)> = None;
    // When every span is one column wide (enlarging, or keeping the width), an output row over
    // one input row is a gather of that row's pixels: a mean of one value is the value.
    let one_column = xs.iter().all(|&(x0, x1)| x1 == x0 + 1);
    for (oy, &(y0, y1)) in ys.iter().enumerate() {
        if prev == Some((y0, y1)) {
            buf.copy_within((oy - 1) * s * 3..oy * s * 3, oy * s * 3);
            continue;
        }
        prev = Some((y0, y1));
        if one_column && y1 == y0 + 1 {
            let row = &f.rgb[y0 * row_bytes..(y0 + 1) * row_bytes];
            let out_row = &mut buf[oy * s * 3..(oy + 1) * s * 3];
            match f.channels {
                3 => gather::<3>(row, xs, out_row),
                _ => gather::<4>(row, xs, out_row),
            }
            continue;
        }
        col.fill(T::default());
        for row in f.rgb[y0 * row_bytes..y1 * row_bytes].chunks_exact(row_bytes) {
            for (c, &p) in col.iter_mut().zip(row) {
                *c += T::from(p);
            }
        }
        let rows = (y1 - y0) as u32;
        let out_row = &mut buf[oy * s * 3..(oy + 1) * s * 3];
        match f.channels {
            3 => average_spans::<3, T>(&col, xs, rows, out_row),
            _ => average_spans::<4, T>(&col, xs, rows, out_row),
        }
    }
}

/// One output row of one-column spans: each pixel is the input pixel at its span's column,
/// written as RGB into `out` (`C` bytes per input pixel).
#[inline(always)] // into each build
fn gather<const C: usize>(row: &[u8], xs: &[(usize, usize)], out: &mut [u8]) {
    for (o, &(x0, _)) in out.chunks_exact_mut(3).zip(xs) {
        o.copy_from_slice(&row[C * x0..C * x0 + 3]);
    }
}

/// One output row: each pixel is the rounded mean of the column sums `col` (`C` per input
/// column, over `rows` input rows) in its span of `xs`, written as RGB into `out`.
#[inline(always)] // into each build
fn average_spans<const C: usize, T: Copy + Into<u32>>(
    col: &[T],
    xs: &[(usize, usize)],
    rows: u32,
    out: &mut [u8],
) {
    for (o, &(x0, x1)) in out.chunks_exact_mut(3).zip(xs) {
        let mut acc = [0u32; 3];
        for c in col[C * x0..C * x1].chunks_exact(C) {
            acc[0] += c[0].into();
            acc[1] += c[1].into();
            acc[2] += c[2].into();
        }
        let cnt = rows * (x1 - x0) as u32;
        for (b, a) in o.iter_mut().zip(acc) {
            *b = ((a + cnt / 2) / cnt) as u8;
        }
    }
}
