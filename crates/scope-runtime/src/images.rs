//! Images the VLM sees, made from rendered frames: downscaled to the VLM resolution, with the
//! grounding a surrogate needs (which instances cover how much of the picture, the room the
//! camera stands in), and ids that are a function of what the image is — never of the order in
//! which things happened — so runs are deterministic under any schedule.

use scope_core::InstanceId;
use scope_core::world::{FrameView, World};
use scope_vlm::request::{Image, ImageId, VisibleInstance};
use std::collections::BTreeMap;

/// What an image is, for its id.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageRole {
    /// A memory frame (an observed view), by its frame index within the episode.
    Frame(u32),
    /// A frontier snapshot, by frontier id.
    Frontier(u32),
    /// A goal picture, by subtask index.
    Goal(u32),
    /// The crop of an object in a memory frame: frame index (below 2^20) and instance id
    /// (below 2^16; HM3D's and generated houses' semantic ids are).
    Crop {
        /// The frame index within the episode.
        frame: u32,
        /// The object's instance id.
        instance: u32,
    },
}

/// The id of an image: the episode's queue index in the top 24 bits, the role in the next 4,
/// the role's number in the low 36. Unique within a process run and stable across schedules.
pub fn image_id(episode: u32, role: ImageRole) -> ImageId {
    let (r, n) = match role {
        ImageRole::Frame(n) => (1u64, u64::from(n)),
        ImageRole::Frontier(n) => (2, u64::from(n)),
        ImageRole::Goal(n) => (3, u64::from(n)),
        ImageRole::Crop { frame, instance } => (
            4,
            (u64::from(frame & 0xF_FFFF) << 16) | u64::from(instance & 0xFFFF),
        ),
    };
    ImageId((u64::from(episode) << 40) | (r << 36) | n)
}

/// Instances visible in an instance channel with their share of the pixels, largest first
/// (ties by id); ids without a category in `world` (0 = nothing) are left out.
pub fn visible_instances(instance: &[u32], world: &dyn World) -> Vec<VisibleInstance> {
    let mut counts: BTreeMap<u32, u32> = BTreeMap::new();
    for &i in instance {
        if i != 0 {
            *counts.entry(i).or_insert(0) += 1;
        }
    }
    let n = instance.len().max(1) as f32;
    let mut out: Vec<VisibleInstance> = counts
        .into_iter()
        .filter_map(|(id, c)| {
            let cat = world.category_of(InstanceId(id))?;
            Some(VisibleInstance {
                id: InstanceId(id),
                category: cat.to_owned(),
                pixel_share: c as f32 / n,
            })
        })
        .collect();
    out.sort_by(|a, b| {
        b.pixel_share
            .total_cmp(&a.pixel_share)
            .then(a.id.cmp(&b.id))
    });
    out
}

/// Errors making an image.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    /// The frame could not be downscaled.
    #[error("cannot downscale a {width}x{height} frame: {message}")]
    Downscale {
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
        /// Why.
        message: String,
    },
}

/// A VLM image from a rendered frame: its colour (RGB or RGBA, `width × height`) box-filtered
/// to `size²` (copied as is when already that size and RGB), grounded with the frame's
/// instance channel.
///
/// # Errors
/// [`ImageError::Downscale`] when the planes do not match the frame's size.
pub fn vlm_image(
    id: ImageId,
    frame: &FrameView<'_>,
    size: u32,
    world: &dyn World,
    camera_xz: [f32; 2],
) -> Result<Image, ImageError> {
    let (width, height) = (frame.width, frame.height);
    let fail = |message: String| ImageError::Downscale {
        width,
        height,
        message,
    };
    frame.check().map_err(|e| fail(e.to_string()))?;
    let pixels: Vec<u8> = if width == size && height == size && frame.rgb_channels == 3 {
        frame.rgb.to_vec()
    } else {
        scope_map::snapshots::downscale_rgb(frame.rgb, frame.rgb_channels, width, height, size)
            .map_err(|e| fail(e.to_string()))?
            .into_raw()
    };
    let img = Image::from_rgb(id, size, size, pixels).map_err(|e| fail(e.to_string()))?;
    Ok(img.with_grounding(
        visible_instances(frame.instance, world),
        world.room_type_at(camera_xz[0], camera_xz[1]),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_ids_are_unique_per_episode_and_role() {
        let a = image_id(3, ImageRole::Frame(7));
        let b = image_id(3, ImageRole::Frontier(7));
        let c = image_id(4, ImageRole::Frame(7));
        let d = image_id(3, ImageRole::Goal(7));
        let all = [a, b, c, d];
        for (i, x) in all.iter().enumerate() {
            for y in &all[i + 1..] {
                assert_ne!(x, y);
            }
        }
        assert_eq!(a, image_id(3, ImageRole::Frame(7)));
    }
}
