//! Frames as PNG files for people to look at: RGB, colour-mapped depth and hashed instance ids.

use super::RenderError;
use image::ImageEncoder;
use std::path::Path;

/// Checks a channel's length against `width × height × per_pixel`; names the path on error.
fn check_len(
    path: &Path,
    got: usize,
    width: u32,
    height: u32,
    per_pixel: usize,
) -> Result<(), RenderError> {
    let expected = width as usize * height as usize * per_pixel;
    if width == 0 || height == 0 {
        return Err(RenderError::Image {
            path: path.display().to_string(),
            message: format!("image size {width}x{height} is empty"),
        });
    }
    if got != expected {
        return Err(RenderError::Image {
            path: path.display().to_string(),
            message: format!(
                "buffer holds {got} values but a {width}x{height} image needs {expected}"
            ),
        });
    }
    Ok(())
}

/// Writes an 8-bit RGB buffer as PNG (fast compression).
fn write_png(path: &Path, rgb: &[u8], width: u32, height: u32) -> Result<(), RenderError> {
    let err = |message: String| RenderError::Image {
        path: path.display().to_string(),
        message,
    };
    let file = std::fs::File::create(path).map_err(|e| err(e.to_string()))?;
    let enc = image::codecs::png::PngEncoder::new_with_quality(
        std::io::BufWriter::new(file),
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Adaptive,
    );
    enc.write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| err(e.to_string()))
}

/// Saves an RGB frame (3 bytes per pixel, row-major) as a PNG at `path`.
///
/// # Errors
/// [`RenderError::Image`] naming the path: a buffer that does not fit `width × height`, an
/// empty image, or a file that cannot be written.
pub fn save_rgb_png(
    path: impl AsRef<Path>,
    rgb: &[u8],
    width: u32,
    height: u32,
) -> Result<(), RenderError> {
    let path = path.as_ref();
    check_len(path, rgb.len(), width, height, 3)?;
    write_png(path, rgb, width, height)
}

/// A perceptual blue → cyan → green → yellow → red ramp for `t` in [0, 1].
fn ramp(t: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 5] = [
        [48.0, 18.0, 140.0],
        [30.0, 150.0, 220.0],
        [60.0, 200.0, 90.0],
        [245.0, 210.0, 40.0],
        [210.0, 40.0, 30.0],
    ];
    let x = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f32;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f32;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    [0, 1, 2].map(|k| (a[k] + (b[k] - a[k]) * f).round() as u8)
}

/// Saves a planar depth frame (metres) as a colour-mapped PNG at `path`: the nearest valid depth
/// is dark blue, the farthest red (blue → cyan → green → yellow → red); pixels with no valid
/// depth (≤ 0 or not finite, i.e. misses under the habitat convention) are black. Returns the
/// `(near, far)` range in metres the colours span (also logged), so a caller can put it in a
/// legend or the file name.
///
/// # Errors
/// As [`save_rgb_png`].
pub fn save_depth_png(
    path: impl AsRef<Path>,
    depth_m: &[f32],
    width: u32,
    height: u32,
) -> Result<(f32, f32), RenderError> {
    let path = path.as_ref();
    check_len(path, depth_m.len(), width, height, 1)?;
    let valid = |d: f32| d.is_finite() && d > 0.0;
    let (near, far) = depth_m
        .iter()
        .copied()
        .filter(|&d| valid(d))
        .fold((f32::MAX, 0.0f32), |(lo, hi), d| (lo.min(d), hi.max(d)));
    let (near, far) = if near > far { (0.0, 0.0) } else { (near, far) };
    let span = (far - near).max(1e-6);
    let mut rgb = Vec::with_capacity(depth_m.len() * 3);
    for &d in depth_m {
        let c = if valid(d) {
            ramp((d - near) / span)
        } else {
            [0, 0, 0]
        };
        rgb.extend_from_slice(&c);
    }
    write_png(path, &rgb, width, height)?;
    tracing::info!(path = %path.display(), near_m = near, far_m = far, "depth image written");
    Ok((near, far))
}

/// A distinct, stable colour per instance id (hashed); black for 0 (no surface).
pub fn instance_color(id: u32) -> [u8; 3] {
    if id == 0 {
        return [0, 0, 0];
    }
    let mut h = id.wrapping_mul(0x9e37_79b9);
    h ^= h >> 16;
    h = h.wrapping_mul(0x85eb_ca6b);
    h ^= h >> 13;
    // Keep every channel away from black so ids never look like misses.
    [
        h as u8 | 0x30,
        (h >> 8) as u8 | 0x30,
        (h >> 16) as u8 | 0x30,
    ]
}

/// Saves an instance-id frame as a PNG at `path`, one hashed colour per id
/// ([`instance_color`]), black where no surface is seen.
///
/// # Errors
/// As [`save_rgb_png`].
pub fn save_instance_png(
    path: impl AsRef<Path>,
    instance: &[u32],
    width: u32,
    height: u32,
) -> Result<(), RenderError> {
    let path = path.as_ref();
    check_len(path, instance.len(), width, height, 1)?;
    let mut rgb = Vec::with_capacity(instance.len() * 3);
    for &id in instance {
        rgb.extend_from_slice(&instance_color(id));
    }
    write_png(path, &rgb, width, height)
}
