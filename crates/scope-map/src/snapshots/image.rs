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
    for oy in 0..s {
        let y0 = oy * h / s;
        let y1 = ((oy + 1) * h / s).max(y0 + 1).min(h);
        for ox in 0..s {
            let x0 = ox * w / s;
            let x1 = ((ox + 1) * w / s).max(x0 + 1).min(w);
            let mut acc = [0u32; 3];
            for y in y0..y1 {
                let row = &rgb[(y * w + x0) * channels..(y * w + x1) * channels];
                for px in row.chunks_exact(channels) {
                    acc[0] += px[0] as u32;
                    acc[1] += px[1] as u32;
                    acc[2] += px[2] as u32;
                }
            }
            let cnt = ((y1 - y0) * (x1 - x0)) as u32;
            let o = (oy * s + ox) * 3;
            for c in 0..3 {
                buf[o + c] = ((acc[c] + cnt / 2) / cnt) as u8;
            }
        }
    }
    Ok(out)
}
