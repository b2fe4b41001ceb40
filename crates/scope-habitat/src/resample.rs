//! Views of another size or field of view from the loaded sensor's frame.
//!
//! A bridge renders with the one sensor its scene was loaded with (`agent.image_width` ×
//! `agent.image_height`, `agent.hfov_deg`), as 3D-Mem's simulator does; the runtime also asks for
//! frontier snapshots (`map.frontier.snapshot_size_px`) and GOAT image goals (their own size and
//! field of view). Both cameras are pinholes at the same pose, so the smaller or narrower view is
//! exactly a resampling of the sensor's frame: every target pixel looks along the ray of its
//! centre, which meets the sensor image at `u = cx + fx·x/(−z)`, `v = cy + fy·y/(−z)` (camera
//! frame, −z forward), and takes the nearest sensor pixel there. Planar depth is the same
//! quantity in both cameras (distance along −z), so depth and instance ids are copied, not
//! interpolated. A view wider than the sensor's cannot be made and is an error.

use scope_core::camera::PinholeIntrinsics;
use scope_core::world::{FrameBuffers, FrameView};

/// For each target pixel, the index of the sensor pixel it takes, row by row.
///
/// # Errors
/// A message when a target pixel's ray falls outside the sensor image (the target view is wider
/// than the sensor's).
pub(crate) fn pixel_map(
    src: &PinholeIntrinsics,
    dst: &PinholeIntrinsics,
) -> Result<Vec<usize>, String> {
    let mut out = Vec::with_capacity(dst.pixel_count());
    for v in 0..dst.height {
        for u in 0..dst.width {
            // The ray through the target pixel's centre, at unit distance along −z.
            let x = (u as f32 + 0.5 - dst.cx) / dst.fx;
            let y = (v as f32 + 0.5 - dst.cy) / dst.fy;
            let su = (src.cx + src.fx * x).floor();
            let sv = (src.cy + src.fy * y).floor();
            // Half a pixel of slack at the border: rounding of equal fields of view.
            let su = if su >= src.width as f32 && su < src.width as f32 + 0.5 {
                src.width as f32 - 1.0
            } else {
                su
            };
            let sv = if sv >= src.height as f32 && sv < src.height as f32 + 0.5 {
                src.height as f32 - 1.0
            } else {
                sv
            };
            if su < 0.0 || sv < 0.0 || su >= src.width as f32 || sv >= src.height as f32 {
                return Err(format!(
                    "a {}x{} view with hfov {:.1}° is wider than the loaded sensor's ({}x{}, hfov \
                     {:.1}°): it cannot be cut from the sensor's frame",
                    dst.width,
                    dst.height,
                    dst.hfov_rad().to_degrees(),
                    src.width,
                    src.height,
                    src.hfov_rad().to_degrees()
                ));
            }
            out.push(sv as usize * src.width as usize + su as usize);
        }
    }
    Ok(out)
}

/// Fills `out` (sized for `dst`; RGB) from the sensor's frame `src` (intrinsics `k`, colour RGB
/// or RGBA) through [`pixel_map`].
///
/// # Errors
/// As [`pixel_map`], and a message when `src` does not fit `k`.
pub(crate) fn resample(
    k: &PinholeIntrinsics,
    src: &FrameView<'_>,
    dst: &PinholeIntrinsics,
    out: FrameBuffers<'_>,
) -> Result<(), String> {
    src.check().map_err(|e| e.to_string())?;
    if (src.width, src.height) != (k.width, k.height) {
        return Err(format!(
            "a {}x{} frame from a {}x{} sensor",
            src.width, src.height, k.width, k.height
        ));
    }
    let map = pixel_map(k, dst)?;
    let c = src.rgb_channels;
    for (i, &j) in map.iter().enumerate() {
        out.depth_m[i] = src.depth_m[j];
        out.instance[i] = src.instance[j];
        out.rgb[3 * i..3 * i + 3].copy_from_slice(&src.rgb[c * j..c * j + 3]);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn k(w: u32, h: u32, hfov: f32) -> PinholeIntrinsics {
        PinholeIntrinsics::from_hfov(w, h, hfov).unwrap()
    }

    #[test]
    fn the_same_camera_maps_every_pixel_to_itself() {
        let a = k(33, 25, 90.0);
        let m = pixel_map(&a, &a).unwrap();
        assert_eq!(m, (0..a.pixel_count()).collect::<Vec<_>>());
    }

    #[test]
    fn a_narrower_view_is_the_centre_of_the_sensor_and_a_wider_one_is_refused() {
        let src = k(100, 100, 90.0);
        // hfov 2·atan(0.5) ≈ 53.13°: the central 50×50 pixels, at 50×50.
        let dst = k(50, 50, 2.0 * 0.5f32.atan().to_degrees());
        let m = pixel_map(&src, &dst).unwrap();
        assert_eq!(m[0], 25 * 100 + 25);
        assert_eq!(m[49 * 50 + 49], 74 * 100 + 74);
        let err = pixel_map(&src, &k(50, 50, 100.0)).unwrap_err();
        assert!(err.contains("wider than the loaded sensor"), "{err}");
    }

    #[test]
    fn planes_are_copied_from_the_mapped_pixels() {
        let src_k = k(4, 4, 90.0);
        let rgba: Vec<u8> = (0..64).collect();
        let depth: Vec<f32> = (0..16).map(|i| i as f32).collect();
        let ids: Vec<u32> = (0..16).collect();
        let src = FrameView {
            width: 4,
            height: 4,
            rgb: &rgba,
            rgb_channels: 4,
            depth_m: &depth,
            instance: &ids,
        };
        let dst = k(2, 2, 90.0);
        let (mut r, mut d, mut i) = (vec![0u8; 12], vec![0f32; 4], vec![0u32; 4]);
        resample(
            &src_k,
            &src,
            &dst,
            FrameBuffers {
                rgb: &mut r,
                depth_m: &mut d,
                instance: &mut i,
            },
        )
        .unwrap();
        // Target pixel centres land on source pixels (1, 1), (3, 1), (1, 3), (3, 3).
        assert_eq!(i, [5, 7, 13, 15]);
        assert_eq!(d, [5.0, 7.0, 13.0, 15.0]);
        // RGBA in, RGB out: pixel 5's bytes 20..23, its alpha (23) dropped.
        assert_eq!(&r[..6], &[20, 21, 22, 28, 29, 30]);
    }

    proptest! {
        #[test]
        fn every_view_no_wider_than_the_sensor_maps_inside_it(
            (sw, sh) in (8u32..200, 8u32..200),
            (dw, dh) in (1u32..200, 1u32..200),
            src_fov in 30.0f32..150.0,
            shrink in 0.2f32..1.0,
        ) {
            let src = k(sw, sh, src_fov);
            // A target whose horizontal and vertical half-extents fit the sensor's.
            let tan_h = (src_fov.to_radians() / 2.0).tan() * shrink;
            let dst_fov = 2.0 * tan_h.atan().to_degrees();
            let dst = k(dw, dh, dst_fov);
            prop_assume!(dh as f32 / dst.fy <= sh as f32 / src.fy);
            let m = pixel_map(&src, &dst).unwrap();
            prop_assert_eq!(m.len(), dst.pixel_count());
            prop_assert!(m.iter().all(|&j| j < src.pixel_count()));
        }
    }
}
