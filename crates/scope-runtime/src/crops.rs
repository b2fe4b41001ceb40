//! Object crops for the decision prompt (METHOD.md §8, §14): every object shown in a snapshot
//! comes with a picture of itself, cut from the snapshot's frame.
//!
//! A crop is planned when a frame is detected ([`plan_crop`]): the detection's mask bounding box
//! (full-resolution pixels) is padded by `crop_padding` of its longer side, grown about its
//! centre to at least `crop_min_px`, clamped to the image, and mapped onto the frame's
//! VLM-resolution image. Its grounding — which instances the crop shows and how much of it —
//! is counted there and then from the full-resolution instance channel, so a crop that shows
//! mostly a neighbour says so. The pixels are cut only when a snapshot shows the object
//! ([`cut_crop`]), from the frame's kept image; perception caches them per (frame, object).

use crate::images::{ImageError, visible_instances_in_rows};
use scope_core::config::SnapshotConfig;
use scope_core::world::World;
use scope_vlm::request::{Image, ImageId, VisibleInstance};

/// Where a crop lies in its frame's VLM-resolution image and what it shows.
#[derive(Clone, Debug, PartialEq)]
pub struct CropPlan {
    /// `[x0, y0, x1, y1)` in pixels of the frame's VLM-resolution image (x1, y1 exclusive;
    /// never empty).
    pub rect: [u32; 4],
    /// Instances inside the crop with their share of its pixels, largest first.
    pub visible: Vec<VisibleInstance>,
}

/// Plans the crop of a detection whose mask box is `bbox_px` (`[u0, v0, u1, v1]`, inclusive,
/// in the `width × height` frame whose instance channel is `instance`), for a frame image kept
/// at `size × size` pixels. `None` when the box lies outside the frame or the buffers do not
/// match its size.
pub fn plan_crop(
    bbox_px: [u32; 4],
    width: u32,
    height: u32,
    instance: &[u32],
    size: u32,
    cfg: &SnapshotConfig,
    world: &dyn World,
) -> Option<CropPlan> {
    let [u0, v0, u1, v1] = bbox_px;
    if width == 0 || height == 0 || u0 > u1 || v0 > v1 || u1 >= width || v1 >= height {
        return None;
    }
    if instance.len() != width as usize * height as usize {
        return None;
    }
    // Full-resolution pixels per VLM-image pixel, along each axis.
    let (sx, sy) = (width as f32 / size as f32, height as f32 / size as f32);
    let pad = (u1 - u0 + 1).max(v1 - v0 + 1) as f32 * cfg.crop_padding;
    let min_w = cfg.crop_min_px as f32 * sx;
    let min_h = cfg.crop_min_px as f32 * sy;
    let span = |lo: u32, hi: u32, min: f32, limit: u32| -> (u32, u32) {
        let (mut a, mut b) = (lo as f32 - pad, hi as f32 + 1.0 + pad);
        if b - a < min {
            let grow = (min - (b - a)) / 2.0;
            a -= grow;
            b += grow;
        }
        // Keep the size where the frame allows it: shift back inside before clamping.
        let limit_f = limit as f32;
        if a < 0.0 {
            b = (b - a).min(limit_f);
            a = 0.0;
        }
        if b > limit_f {
            a = (a - (b - limit_f)).max(0.0);
            b = limit_f;
        }
        (a.floor() as u32, (b.ceil() as u32).min(limit))
    };
    let (fu0, fu1) = span(u0, u1, min_w, width);
    let (fv0, fv1) = span(v0, v1, min_h, height);
    let inside = (fv0..fv1).map(|v| {
        let row = v as usize * width as usize;
        &instance[row + fu0 as usize..row + fu1 as usize]
    });
    let to_small = |x: u32, s: f32, end: bool| -> u32 {
        let p = x as f32 / s;
        let p = if end { p.ceil() } else { p.floor() };
        (p as u32).min(size)
    };
    let mut rect = [
        to_small(fu0, sx, false),
        to_small(fv0, sy, false),
        to_small(fu1, sx, true),
        to_small(fv1, sy, true),
    ];
    // Never empty: at least one pixel of the small image.
    if rect[2] <= rect[0] {
        rect[0] = rect[0].min(size - 1);
        rect[2] = rect[0] + 1;
    }
    if rect[3] <= rect[1] {
        rect[1] = rect[1].min(size - 1);
        rect[3] = rect[1] + 1;
    }
    Some(CropPlan {
        rect,
        visible: visible_instances_in_rows(inside, world),
    })
}

/// Cuts a planned crop out of its frame's image (RGB, `frame.width × frame.height`), as a VLM
/// image with id `id` and the plan's grounding (the room of the frame).
///
/// # Errors
/// [`ImageError::Downscale`] when the plan's rectangle does not fit the frame image or the
/// frame image has no pixels.
pub fn cut_crop(frame: &Image, plan: &CropPlan, id: ImageId) -> Result<Image, ImageError> {
    let [x0, y0, x1, y1] = plan.rect;
    let fail = |message: String| ImageError::Downscale {
        width: frame.width,
        height: frame.height,
        message,
    };
    if x1 > frame.width || y1 > frame.height || x0 >= x1 || y0 >= y1 {
        return Err(fail(format!(
            "crop [{x0}, {y0}, {x1}, {y1}) does not fit the frame image"
        )));
    }
    let rgb = &frame.rgb;
    let stride = frame.width as usize * 3;
    if rgb.len() != stride * frame.height as usize {
        return Err(fail("the frame image has no pixels".to_owned()));
    }
    let mut out = Vec::with_capacity(((x1 - x0) * (y1 - y0) * 3) as usize);
    for y in y0..y1 {
        let row = y as usize * stride;
        out.extend_from_slice(&rgb[row + x0 as usize * 3..row + x1 as usize * 3]);
    }
    let img = Image::from_rgb(id, x1 - x0, y1 - y0, out).map_err(|e| fail(e.to_string()))?;
    Ok(img.with_grounding(plan.visible.clone(), frame.room_type.clone()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use scope_core::InstanceId;

    /// One generated house as a world, built once for every test of this module.
    fn scene() -> &'static scope_sim::sim_world::SimWorld {
        static WORLD: std::sync::OnceLock<scope_sim::sim_world::SimWorld> =
            std::sync::OnceLock::new();
        WORLD.get_or_init(|| {
            let cfg = scope_core::config::ScopeConfig::default();
            let scene = scope_sim::scene::generate::generate(0, &cfg.scene, &cfg.agent)
                .expect("a generated house");
            scope_sim::sim_world::SimWorld::new(scene, &cfg).expect("its world")
        })
    }

    /// A `w × h` instance channel with instance `id` on `[u0, u1] × [v0, v1]`.
    fn channel(w: u32, h: u32, id: u32, b: [u32; 4]) -> Vec<u32> {
        (0..h)
            .flat_map(|v| {
                (0..w).map(move |u| {
                    if (b[0]..=b[2]).contains(&u) && (b[1]..=b[3]).contains(&v) {
                        id
                    } else {
                        0
                    }
                })
            })
            .collect()
    }

    #[test]
    fn a_crop_is_the_padded_box_mapped_to_the_small_image_and_shows_its_object() {
        let scene = scene();
        let id = scene.scene().objects.first().expect("objects").instance.0;
        let cfg = SnapshotConfig {
            crop_padding: 0.25,
            crop_min_px: 4,
            ..SnapshotConfig::default()
        };
        // A 40 × 40 box at (100..139, 60..99) in a 400² frame, kept at 100².
        let b = [100, 60, 139, 99];
        let inst = channel(400, 400, id, b);
        let p = plan_crop(b, 400, 400, &inst, 100, &cfg, scene).unwrap();
        // Padded by 10 px each side: 90..150 × 50..110 → /4 → 22..38 (ceil 37.5) × 12..28.
        assert_eq!(p.rect, [22, 12, 38, 28]);
        // The object covers 40²/60² of the crop.
        assert_eq!(p.visible.len(), 1);
        assert_eq!(p.visible[0].id, InstanceId(id));
        assert!((p.visible[0].pixel_share - 1600.0 / 3600.0).abs() < 1e-6);
        // Cutting it from a frame image whose pixel (x, y) is (x, y, 7).
        let rgb: Vec<u8> = (0..100u32)
            .flat_map(|y| (0..100u32).flat_map(move |x| [x as u8, y as u8, 7]))
            .collect();
        let frame = Image::from_rgb(ImageId(1), 100, 100, rgb).unwrap();
        let c = cut_crop(&frame, &p, ImageId(2)).unwrap();
        assert_eq!((c.width, c.height), (16, 16));
        assert_eq!(&c.rgb[..3], &[22, 12, 7]);
        let last = c.rgb.len() - 3;
        assert_eq!(&c.rgb[last..], &[37, 27, 7]);
        assert_eq!(c.visible, p.visible);
    }

    #[test]
    fn small_boxes_grow_to_the_minimum_and_edges_clamp() {
        let scene = scene();
        let cfg = SnapshotConfig {
            crop_padding: 0.0,
            crop_min_px: 20,
            ..SnapshotConfig::default()
        };
        let inst = vec![0u32; 200 * 200];
        // A 2-pixel box in the corner: grows to 20 small pixels (40 full), shifted inside.
        let p = plan_crop([0, 0, 1, 1], 200, 200, &inst, 100, &cfg, scene).unwrap();
        assert_eq!(p.rect, [0, 0, 20, 20]);
        assert!(p.visible.is_empty());
        // Out of the frame or mismatched buffers: no crop.
        assert!(plan_crop([0, 0, 200, 5], 200, 200, &inst, 100, &cfg, scene).is_none());
        assert!(plan_crop([0, 0, 5, 5], 200, 199, &inst, 100, &cfg, scene).is_none());
        let frame = Image::from_rgb(ImageId(1), 10, 10, vec![0u8; 300]).unwrap();
        let bad = CropPlan {
            rect: [5, 5, 11, 8],
            visible: Vec::new(),
        };
        assert!(cut_crop(&frame, &bad, ImageId(3)).is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(96))]

        #[test]
        fn a_crop_lies_in_the_image_and_covers_its_box(
            (w, h) in (8u32..300, 8u32..300),
            size in 8u32..200,
            a in (0.0f32..1.0, 0.0f32..1.0, 0.0f32..1.0, 0.0f32..1.0),
            padding in 0.0f32..1.0,
            min_px in 1u32..8,
        ) {
            let scene = scene();
            let cfg = SnapshotConfig {
                crop_padding: padding,
                crop_min_px: min_px.min(size),
                ..SnapshotConfig::default()
            };
            let pick = |t: f32, n: u32| ((t * n as f32) as u32).min(n - 1);
            let (ua, ub) = (pick(a.0, w), pick(a.1, w));
            let (va, vb) = (pick(a.2, h), pick(a.3, h));
            let b = [ua.min(ub), va.min(vb), ua.max(ub), va.max(vb)];
            let inst = vec![0u32; (w * h) as usize];
            let p = plan_crop(b, w, h, &inst, size, &cfg, scene).unwrap();
            let [x0, y0, x1, y1] = p.rect;
            prop_assert!(x0 < x1 && y0 < y1 && x1 <= size && y1 <= size, "{:?}", p.rect);
            // The box, mapped to the small image, lies inside the crop.
            let (sx, sy) = (w as f32 / size as f32, h as f32 / size as f32);
            prop_assert!((x0 as f32) <= b[0] as f32 / sx + 1e-3);
            prop_assert!((y0 as f32) <= b[1] as f32 / sy + 1e-3);
            prop_assert!((x1 as f32) + 1e-3 >= ((b[2] + 1) as f32 / sx).min(size as f32));
            prop_assert!((y1 as f32) + 1e-3 >= ((b[3] + 1) as f32 / sy).min(size as f32));
        }
    }
}
