//! Images the VLM sees, made from rendered frames: downscaled to the VLM resolution, with the
//! grounding a surrogate needs (which instances cover how much of the picture, the room the
//! camera stands in), and ids that are a function of what the image is — never of the order in
//! which things happened — so runs are deterministic under any schedule.

use scope_core::InstanceId;
use scope_core::isa::Isa;
use scope_core::world::{FrameView, World};
use scope_vlm::request::{Image, ImageId, VisibleInstance};
use std::sync::Arc;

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
    visible_instances_in_rows(std::iter::once(instance), world)
}

/// [`visible_instances`] over a region given as its rows (slices of an instance channel, in
/// any order): each id's share is of all the rows' pixels together. Nothing is copied; the
/// pixels are counted run by run of one id, so a rendered channel (long runs) costs about a
/// comparison per pixel.
pub fn visible_instances_in_rows<'a>(
    rows: impl IntoIterator<Item = &'a [u32]>,
    world: &dyn World,
) -> Vec<VisibleInstance> {
    let (counts, total) = counts_of(rows.into_iter());
    let n = total.max(1) as f32;
    // The sort below orders them wholly (ties by id), so the counts go in as first seen.
    let mut out: Vec<VisibleInstance> = counts
        .counts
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

/// [`count_rows`] in the fastest build this CPU runs.
fn counts_of<'a>(rows: impl Iterator<Item = &'a [u32]>) -> (InstanceCounts, usize) {
    match Isa::detect() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Isa::detect` found AVX2, the only feature the function enables.
        Isa::Avx2 => unsafe { count_rows_avx2(rows) },
        Isa::Portable => count_rows(rows),
    }
}

/// [`count_rows`] compiled for AVX2 (a run's blocks compared 8 ids at a time).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn count_rows_avx2<'a>(rows: impl Iterator<Item = &'a [u32]>) -> (InstanceCounts, usize) {
    count_rows(rows)
}

/// The counts of `rows`' ids, and how many pixels the rows hold.
#[inline(always)] // into each build
fn count_rows<'a>(rows: impl Iterator<Item = &'a [u32]>) -> (InstanceCounts, usize) {
    let mut counts = InstanceCounts::default();
    let mut total = 0usize;
    for row in rows {
        total += row.len();
        counts.add_row(row);
    }
    (counts, total)
}

/// Pixel counts per non-zero instance id, gathered run by run.
#[derive(Default)]
struct InstanceCounts {
    /// `(id, pixels)`, in order of first sight (a frame shows tens of ids, so a linear search
    /// from the last hit is cheaper than a map).
    counts: Vec<(u32, u64)>,
    /// Index in `counts` of the id last added.
    last: usize,
}

impl InstanceCounts {
    /// Counts one row's pixels.
    #[inline(always)] // into each build of `count_rows`
    fn add_row(&mut self, row: &[u32]) {
        let mut i = 0;
        while i < row.len() {
            let id = row[i];
            let len = scope_core::runs::run_length(&row[i..]);
            if id != 0 {
                self.add(id, len as u64);
            }
            i += len;
        }
    }

    fn add(&mut self, id: u32, n: u64) {
        if let Some(e) = self.counts.get_mut(self.last)
            && e.0 == id
        {
            e.1 += n;
            return;
        }
        match self.counts.iter().position(|e| e.0 == id) {
            Some(k) => {
                self.counts[k].1 += n;
                self.last = k;
            }
            None => {
                self.last = self.counts.len();
                self.counts.push((id, n));
            }
        }
    }

    /// The counts by increasing id.
    #[cfg(test)]
    fn into_sorted(mut self) -> Vec<(u32, u64)> {
        self.counts.sort_unstable_by_key(|e| e.0);
        self.counts
    }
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

/// A colour frame (`channels` bytes per pixel, `width × height`) box-filtered to `size²` RGB
/// ([`scope_map::downscale_rgb`]), written straight into the shared buffer an [`Image`] keeps:
/// one allocation of the picture, no copy of it. An RGB frame already `size²` is copied as is
/// (what the filter would give, without its pass).
///
/// # Errors
/// What [`scope_map::downscale_rgb_into`] returns for planes that do not match the size.
pub fn downscaled(
    rgb: &[u8],
    channels: usize,
    width: u32,
    height: u32,
    size: u32,
) -> Result<Arc<[u8]>, scope_map::MapError> {
    if width == size && height == size && channels == 3 && rgb.len() == rgb_len(size) {
        return Ok(Arc::from(rgb));
    }
    let zeroed = Arc::<[u8]>::new_zeroed_slice(rgb_len(size));
    // SAFETY: every bit pattern, all zeros included, is a valid `u8`.
    let mut pixels = unsafe { zeroed.assume_init() };
    let Some(out) = Arc::get_mut(&mut pixels) else {
        unreachable!("a buffer just allocated has no other owner");
    };
    scope_map::downscale_rgb_into(rgb, channels, width, height, size, out)?;
    Ok(pixels)
}

/// Bytes of a `size²` RGB picture.
fn rgb_len(size: u32) -> usize {
    size as usize * size as usize * 3
}

/// A VLM image from a rendered frame: its colour (RGB or RGBA, `width × height`) box-filtered
/// to `size²` ([`downscaled`]), grounded with the frame's instance channel.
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
    let pixels = downscaled(frame.rgb, frame.rgb_channels, width, height, size)
        .map_err(|e| fail(e.to_string()))?;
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
    fn a_picture_downscaled_in_place_is_the_box_filter_s() {
        // 160² RGB enlarged to 360², 90² RGBA reduced to 36², 48² RGB and RGBA kept at 48²:
        // the bytes of `downscale_rgb`.
        for (w, channels, size) in [
            (160u32, 3usize, 360u32),
            (90, 4, 36),
            (48, 3, 48),
            (48, 4, 48),
        ] {
            let rgb: Vec<u8> = (0..(w * w) as usize * channels)
                .map(|i| (i * 37 % 251) as u8)
                .collect();
            let kept = downscaled(&rgb, channels, w, w, size).unwrap();
            let reference = scope_map::downscale_rgb(&rgb, channels, w, w, size).unwrap();
            assert_eq!(&kept[..], reference.as_raw().as_slice());
        }
        assert!(
            downscaled(&[0u8; 10], 3, 4, 4, 2).is_err(),
            "planes of the wrong size"
        );
    }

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

    /// The counts a map of every pixel gives, by increasing id.
    fn brute(rows: &[&[u32]]) -> Vec<(u32, u64)> {
        let mut m = std::collections::BTreeMap::new();
        for &i in rows.iter().flat_map(|r| r.iter()) {
            if i != 0 {
                *m.entry(i).or_insert(0u64) += 1;
            }
        }
        m.into_iter().collect()
    }

    proptest::proptest! {
        #[test]
        fn run_counts_equal_a_count_of_every_pixel(
            // Runs of a few ids (0 among them), cut into rows of any width.
            runs in proptest::collection::vec((0u32..6, 1usize..40), 0..60),
            width in 1usize..70,
        ) {
            let px: Vec<u32> = runs.iter().flat_map(|&(id, n)| std::iter::repeat_n(id, n)).collect();
            let rows: Vec<&[u32]> = px.chunks(width).collect();
            let mut c = InstanceCounts::default();
            for r in &rows {
                c.add_row(r);
            }
            proptest::prop_assert_eq!(c.into_sorted(), brute(&rows));
            let (fast, n) = counts_of(rows.iter().copied());
            proptest::prop_assert_eq!(n, px.len());
            proptest::prop_assert_eq!(fast.into_sorted(), brute(&rows));
            let (portable, _) = Isa::portable_in(|| counts_of(rows.iter().copied()));
            proptest::prop_assert_eq!(portable.into_sorted(), brute(&rows));
        }
    }
}
