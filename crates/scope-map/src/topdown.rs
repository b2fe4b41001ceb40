//! The top-down map image, for reports and the dashboard: occupancy, explored area, frontiers
//! with their ids, objects, the trajectory, the agent, and optionally a scalar layer (the
//! potential graph's values) blended over the map.
//!
//! The image is drawn into an [`RgbImage`] with `px_per_cell` pixels per map cell; image column
//! = world x, image row = world z (so the top of the image is −z, the direction a heading of 0
//! looks along). Frontier ids are drawn with a built-in 3 × 5 pixel digit font (scaled), so no
//! font file or system font is needed. [`encode_png`] encodes with the fast PNG level.
//!
//! Colours: not navigable (unknown or obstacle) dark grey; navigable off the island grey-blue;
//! island, unexplored light blue; island, explored near white; frontier cells orange; objects
//! red; trajectory blue; agent green.

use crate::error::MapError;
use crate::frontier::Frontier;
use crate::volume::OccupancyGrid;
use image::{Rgb, RgbImage};
use scope_core::Point3;

/// A scalar field over the floor to blend over the map (e.g. exploration values of the potential
/// graph), on its own grid of `cell_m` cells from `origin_xz`, row-major along z.
#[derive(Clone, Copy, Debug)]
pub struct ScalarLayer<'a> {
    /// World `(x, z)` of the grid's smallest corner (metres).
    pub origin_xz: [f32; 2],
    /// Cell side (metres).
    pub cell_m: f32,
    /// Columns (along x).
    pub width: usize,
    /// Rows (along z).
    pub depth: usize,
    /// Values, row-major; NaN = no value.
    pub values: &'a [f32],
    /// Values mapped to the ends of the colour ramp (blue at `min`, red at `max`).
    pub range: (f32, f32),
    /// Blend weight of the layer in [0, 1].
    pub alpha: f32,
}

/// Everything a top-down image may show.
#[derive(Clone, Copy, Debug)]
pub struct TopDownLayers<'a> {
    /// Occupancy, island and explored cells (sets the image's extent).
    pub occupancy: &'a OccupancyGrid,
    /// Frontiers (cells and ids).
    pub frontiers: &'a [Frontier],
    /// Object centres (habitat frame).
    pub objects: &'a [Point3],
    /// The agent's positions so far.
    pub trajectory: &'a [Point3],
    /// The agent's current position.
    pub agent: Option<Point3>,
    /// An optional scalar layer.
    pub scalar: Option<ScalarLayer<'a>>,
}

const DIGITS: [[u8; 5]; 10] = [
    [0b111, 0b101, 0b101, 0b101, 0b111],
    [0b010, 0b110, 0b010, 0b010, 0b111],
    [0b111, 0b001, 0b111, 0b100, 0b111],
    [0b111, 0b001, 0b111, 0b001, 0b111],
    [0b101, 0b101, 0b111, 0b001, 0b001],
    [0b111, 0b100, 0b111, 0b001, 0b111],
    [0b111, 0b100, 0b111, 0b101, 0b111],
    [0b111, 0b001, 0b010, 0b010, 0b010],
    [0b111, 0b101, 0b111, 0b101, 0b111],
    [0b111, 0b101, 0b111, 0b001, 0b111],
];

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

/// Draws `text` (digits only; other characters are skipped) with its top-left corner at
/// `(x, y)`, each font pixel `scale` image pixels, on a white box.
fn draw_number(img: &mut RgbImage, x: i64, y: i64, text: &str, scale: i64, c: Rgb<u8>) {
    let digits: Vec<usize> = text
        .chars()
        .filter_map(|ch| ch.to_digit(10))
        .map(|d| d as usize)
        .collect();
    let w = digits.len() as i64 * 4 * scale + scale;
    for yy in -scale..6 * scale {
        for xx in -scale..w {
            put(img, x + xx, y + yy, Rgb([255, 255, 255]));
        }
    }
    for (i, d) in digits.iter().enumerate() {
        for (row, bits) in DIGITS[*d].iter().enumerate() {
            for col in 0..3 {
                if bits & (0b100 >> col) != 0 {
                    for sy in 0..scale {
                        for sx in 0..scale {
                            put(
                                img,
                                x + (i as i64 * 4 + col) * scale + sx,
                                y + row as i64 * scale + sy,
                                c,
                            );
                        }
                    }
                }
            }
        }
    }
}

fn ramp(t: f32) -> [f32; 3] {
    let t = t.clamp(0.0, 1.0);
    // Blue → cyan → yellow → red.
    if t < 0.33 {
        let s = t / 0.33;
        [0.0, 255.0 * s, 255.0]
    } else if t < 0.66 {
        let s = (t - 0.33) / 0.33;
        [255.0 * s, 255.0, 255.0 * (1.0 - s)]
    } else {
        let s = (t - 0.66) / 0.34;
        [255.0, 255.0 * (1.0 - s), 0.0]
    }
}

/// The colour of window cell `i` (row-major): its occupancy, blended with the scalar layer on
/// the agent's island, orange when it is a `frontier` cell.
fn cell_colour(layers: &TopDownLayers<'_>, i: usize, frontier: bool) -> [u8; 3] {
    if frontier {
        return [255, 140, 0];
    }
    let occ = layers.occupancy;
    let win = occ.window;
    let mut col = if !occ.navigable[i] {
        [45.0, 45.0, 48.0]
    } else if !occ.island[i] {
        [95.0, 95.0, 120.0]
    } else if occ.explored[i] {
        [236.0, 236.0, 232.0]
    } else {
        [160.0, 180.0, 210.0]
    };
    if let Some(sc) = &layers.scalar
        && occ.island[i]
    {
        let [x, z] = win.cell(i).center_xz(win.cell_m);
        let gx = ((x - sc.origin_xz[0]) / sc.cell_m).floor();
        let gz = ((z - sc.origin_xz[1]) / sc.cell_m).floor();
        if gx >= 0.0 && gz >= 0.0 && (gx as usize) < sc.width && (gz as usize) < sc.depth {
            let v = sc.values[gz as usize * sc.width + gx as usize];
            if v.is_finite() {
                let span = (sc.range.1 - sc.range.0).max(1e-6);
                let r = ramp((v - sc.range.0) / span);
                let a = sc.alpha.clamp(0.0, 1.0);
                for k in 0..3 {
                    col[k] = col[k] * (1.0 - a) + r[k] * a;
                }
            }
        }
    }
    col.map(|c| c as u8)
}

/// Renders the layers with `px_per_cell` (at least 1) pixels per map cell.
pub fn render_topdown(layers: &TopDownLayers<'_>, px_per_cell: u32) -> RgbImage {
    let occ = layers.occupancy;
    let win = occ.window;
    let s = px_per_cell.max(1);
    let mut img = RgbImage::new(win.width as u32 * s, win.depth as u32 * s);
    // The frontier cells as a mask over the window (cells outside it are not drawn).
    let mut frontier = vec![false; win.len()];
    for c in layers.frontiers.iter().flat_map(|f| f.cells.iter()) {
        if let Some(i) = win.index(*c) {
            frontier[i] = true;
        }
    }
    let (s_px, row_px) = (s as usize, win.width * s as usize);
    let mut row_rgb = vec![0u8; 3 * row_px];
    for (r, out) in img.chunks_exact_mut(3 * row_px * s_px).enumerate() {
        // One image row per map row, then copied down to the cell's other pixel rows.
        for (col, px) in row_rgb.chunks_exact_mut(3 * s_px).enumerate() {
            let colour = cell_colour(layers, r * win.width + col, frontier[r * win.width + col]);
            for p in px.chunks_exact_mut(3) {
                p.copy_from_slice(&colour);
            }
        }
        for line in out.chunks_exact_mut(3 * row_px) {
            line.copy_from_slice(&row_rgb);
        }
    }
    let to_px = |p: &Point3| -> (i64, i64) {
        (
            ((p.x / win.cell_m - win.min.x as f32) * s as f32) as i64,
            ((p.z / win.cell_m - win.min.z as f32) * s as f32) as i64,
        )
    };
    // Trajectory.
    for w in layers.trajectory.windows(2) {
        let (a, b) = (to_px(&w[0]), to_px(&w[1]));
        let n = (b.0 - a.0).abs().max((b.1 - a.1).abs()).max(1);
        for t in 0..=n {
            let x = a.0 + (b.0 - a.0) * t / n;
            let y = a.1 + (b.1 - a.1) * t / n;
            put(&mut img, x, y, Rgb([30, 90, 230]));
            put(&mut img, x + 1, y, Rgb([30, 90, 230]));
        }
    }
    let r = (s as i64).max(2);
    for o in layers.objects {
        let (x, y) = to_px(o);
        for dy in -r..=r {
            for dx in -r..=r {
                put(&mut img, x + dx, y + dy, Rgb([210, 30, 30]));
            }
        }
    }
    if let Some(a) = layers.agent {
        let (x, y) = to_px(&a);
        let rr = 2 * r;
        for dy in -rr..=rr {
            for dx in -rr..=rr {
                if dx * dx + dy * dy <= rr * rr {
                    put(&mut img, x + dx, y + dy, Rgb([20, 170, 60]));
                }
            }
        }
    }
    let scale = (s as i64).clamp(1, 3);
    for f in layers.frontiers {
        let (x, y) = to_px(&f.centroid);
        draw_number(&mut img, x, y, &f.id.0.to_string(), scale, Rgb([0, 0, 0]));
    }
    img
}

/// Encodes an image as PNG with the fast compression level.
///
/// # Errors
/// [`MapError::Image`] when encoding fails.
pub fn encode_png(img: &RgbImage) -> Result<Vec<u8>, MapError> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new_with_quality(
        &mut out,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Adaptive,
    )
    .write_image(
        img.as_raw(),
        img.width(),
        img.height(),
        image::ExtendedColorType::Rgb8,
    )
    .map_err(|e| MapError::Image(e.to_string()))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frontier::FrontierTracker;
    use crate::grid::Cell;
    use crate::grid::GridWindow;
    use scope_core::config::FrontierConfig;

    #[test]
    fn draws_layers_where_they_are() {
        let window = GridWindow {
            min: Cell::new(0, 0),
            width: 40,
            depth: 30,
            cell_m: 0.1,
        };
        let n = window.len();
        let occ = OccupancyGrid {
            window,
            navigable: (0..n).map(|i| window.cell(i).z < 25).collect(),
            island: (0..n).map(|i| window.cell(i).z < 25).collect(),
            explored: (0..n).map(|i| window.cell(i).x < 20).collect(),
            agent_cell: Cell::new(5, 5),
            floor_y: 0.0,
        };
        let agent = Point3::new(0.55, 0.0, 0.55);
        let mut tr = FrontierTracker::new(&FrontierConfig::default());
        tr.update(&occ, &agent, 0);
        assert_eq!(tr.frontiers().len(), 1);
        let values: Vec<f32> = vec![1.0, 5.0, 1.0, 5.0];
        let img = render_topdown(
            &TopDownLayers {
                occupancy: &occ,
                frontiers: tr.frontiers(),
                objects: &[Point3::new(1.05, 0.5, 2.05)],
                trajectory: &[agent, Point3::new(1.55, 0.0, 0.55)],
                agent: Some(agent),
                scalar: Some(ScalarLayer {
                    origin_xz: [0.0, 0.0],
                    cell_m: 2.0,
                    width: 2,
                    depth: 2,
                    values: &values,
                    range: (1.0, 5.0),
                    alpha: 0.5,
                }),
            },
            4,
        );
        assert_eq!((img.width(), img.height()), (160, 120));
        // Obstacle row (z ≥ 25) is dark, a frontier cell orange, the object red.
        assert_eq!(img.get_pixel(2, 118).0, [45, 45, 48]);
        assert_eq!(img.get_pixel(35 * 4 + 1, 22 * 4 + 1).0, [255, 140, 0]);
        assert_eq!(img.get_pixel(42, 82).0, [210, 30, 30]);
        // Scalar layer: the explored cell (15, 15) lies in the value-1 (blue) cell of the layer.
        let p = img.get_pixel(15 * 4, 15 * 4 + 1).0;
        assert!(p[2] > p[0] + 50, "{p:?}");
        let png = encode_png(&img).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
}
