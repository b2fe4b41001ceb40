//! Downscaling frames to the VLM resolution, the only size at which snapshot images are kept.

use crate::error::MapError;
use image::RgbImage;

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
    let mut out = RgbImage::new(size, size);
    let (w, h) = (width as usize, height as usize);
    let s = size as usize;
    let buf: &mut [u8] = &mut out;
    // Output column `ox` covers input columns [ox·w/s, max((ox+1)·w/s, that + 1)), rows alike.
    let span = |o: usize, n: usize| {
        let a = o * n / s;
        (a, ((o + 1) * n / s).max(a + 1).min(n))
    };
    if w >= s && h >= s {
        // Shrinking: the spans partition the input, so each input pixel adds to one output
        // pixel. Sum each input row into its output row's column sums, one pass over the frame.
        let bin: Vec<u32> = (0..s)
            .flat_map(|ox| {
                let (x0, x1) = span(ox, w);
                std::iter::repeat_n(ox as u32, x1 - x0)
            })
            .collect();
        let mut acc = vec![0u32; 3 * s];
        for oy in 0..s {
            let (y0, y1) = span(oy, h);
            acc.fill(0);
            for y in y0..y1 {
                let row = &rgb[y * w * channels..(y + 1) * w * channels];
                for (px, &ox) in row.chunks_exact(channels).zip(&bin) {
                    let a = &mut acc[3 * ox as usize..3 * ox as usize + 3];
                    a[0] += u32::from(px[0]);
                    a[1] += u32::from(px[1]);
                    a[2] += u32::from(px[2]);
                }
            }
            for ox in 0..s {
                let (x0, x1) = span(ox, w);
                let cnt = ((y1 - y0) * (x1 - x0)) as u32;
                let o = (oy * s + ox) * 3;
                for c in 0..3 {
                    buf[o + c] = ((acc[3 * ox + c] + cnt / 2) / cnt) as u8;
                }
            }
        }
        return Ok(out);
    }
    // Enlarging along an axis: spans overlap. Per output row, sum its input rows into column
    // sums once, then each output pixel adds the columns of its span; an output row whose span
    // equals the previous one's is a copy of it (enlarging repeats rows).
    let xs: Vec<(usize, usize)> = (0..s).map(|ox| span(ox, w)).collect();
    let mut col = vec![0u32; 3 * w];
    let mut prev: Option<(usize, usize)> = None;
    for oy in 0..s {
        let (y0, y1) = span(oy, h);
        if prev == Some((y0, y1)) {
            buf.copy_within((oy - 1) * s * 3..oy * s * 3, oy * s * 3);
            continue;
        }
        prev = Some((y0, y1));
        col.fill(0);
        for y in y0..y1 {
            let row = &rgb[y * w * channels..(y + 1) * w * channels];
            for (c, px) in col.chunks_exact_mut(3).zip(row.chunks_exact(channels)) {
                c[0] += u32::from(px[0]);
                c[1] += u32::from(px[1]);
                c[2] += u32::from(px[2]);
            }
        }
        let rows = (y1 - y0) as u32;
        for (ox, &(x0, x1)) in xs.iter().enumerate() {
            let mut acc = [0u32; 3];
            for c in col[3 * x0..3 * x1].chunks_exact(3) {
                acc[0] += c[0];
                acc[1] += c[1];
                acc[2] += c[2];
            }
            let cnt = rows * (x1 - x0) as u32;
            let o = (oy * s + ox) * 3;
            for c in 0..3 {
                buf[o + c] = ((acc[c] + cnt / 2) / cnt) as u8;
            }
        }
    }
    Ok(out)
}
