//! The per-category object builders: each object's parts in its own frame (see the parent
//! module's docs), with the shades of its colour that its parts carry.

use super::{Part, Primitive};
use crate::scene::{Material, ObjectSpec};

/// `rgb` scaled by `f` (< 1 darker, > 1 lighter), saturating.
fn shade(rgb: [u8; 3], f: f32) -> [u8; 3] {
    rgb.map(|c| (c as f32 * f).round().clamp(0.0, 255.0) as u8)
}

/// `rgb` blended towards `target` by `t` in [0, 1].
fn blend(rgb: [u8; 3], target: [u8; 3], t: f32) -> [u8; 3] {
    let mut out = [0u8; 3];
    for k in 0..3 {
        let v = rgb[k] as f32 * (1.0 - t) + target[k] as f32 * t;
        out[k] = v.round().clamp(0.0, 255.0) as u8;
    }
    out
}

const WHITE: [u8; 3] = [240, 238, 232];
pub(super) const BLACK: [u8; 3] = [18, 18, 22];
const METAL: [u8; 3] = [170, 172, 178];
const TERRACOTTA: [u8; 3] = [165, 92, 62];
const GLASS: [u8; 3] = [170, 200, 210];

/// Builds the parts of one object in its local frame: coordinates are metres from the
/// bottom-back-left corner of the bounding box (x ∈ [0, w], y ∈ [0, h], z ∈ [0, d], the front at
/// z = d), converted to world parts by the object's yaw and centre.
struct Local<'a> {
    obj: &'a ObjectSpec,
    w: f32,
    h: f32,
    d: f32,
    /// Quarter turns of the yaw, in 0..4.
    quarter: i64,
    parts: Vec<Part>,
}

impl<'a> Local<'a> {
    fn new(obj: &'a ObjectSpec) -> Self {
        let quarter = ((obj.yaw_rad / std::f32::consts::FRAC_PI_2).round() as i64).rem_euclid(4);
        let [w, h, d] = obj.size.map(|s| s.max(1e-3));
        Self {
            obj,
            w,
            h,
            d,
            quarter,
            parts: Vec::new(),
        }
    }

    /// A local offset from the object's centre turned into the world frame (a rotation about +y
    /// by `quarter` × π/2: local +z goes to world +x after one quarter turn).
    fn rotate(&self, x: f32, y: f32, z: f32) -> [f32; 3] {
        match self.quarter {
            1 => [z, y, -x],
            2 => [-x, y, -z],
            3 => [-z, y, x],
            _ => [x, y, z],
        }
    }

    fn to_world(&self, x: f32, y: f32, z: f32) -> [f32; 3] {
        let r = self.rotate(x - self.w / 2.0, y - self.h / 2.0, z - self.d / 2.0);
        let c = self.obj.center;
        [c[0] + r[0], c[1] + r[1], c[2] + r[2]]
    }

    /// Adds the local box `[min, max]`, clamped into the bounding box; skipped when degenerate.
    fn boxed(&mut self, min: [f32; 3], max: [f32; 3], rgb: [u8; 3], material: Material) {
        let lim = [self.w, self.h, self.d];
        let mut lo = [0f32; 3];
        let mut hi = [0f32; 3];
        for k in 0..3 {
            lo[k] = min[k].clamp(0.0, lim[k]);
            hi[k] = max[k].clamp(0.0, lim[k]);
            let extent = hi[k] - lo[k];
            if extent.is_nan() || extent <= 1e-4 {
                return;
            }
        }
        let center = self.to_world(
            (lo[0] + hi[0]) / 2.0,
            (lo[1] + hi[1]) / 2.0,
            (lo[2] + hi[2]) / 2.0,
        );
        let half = [
            (hi[0] - lo[0]) / 2.0,
            (hi[1] - lo[1]) / 2.0,
            (hi[2] - lo[2]) / 2.0,
        ];
        let half_extents = if self.quarter % 2 == 1 {
            [half[2], half[1], half[0]]
        } else {
            half
        };
        self.parts.push(Part {
            primitive: Primitive::Box {
                center,
                half_extents,
            },
            instance: self.obj.instance,
            rgb,
            material,
        });
    }

    /// Adds a vertical cylinder with its axis at local `(x, z)`, spanning `y0..y1`; the radius is
    /// shrunk so it stays inside the bounding box; skipped when degenerate.
    #[allow(clippy::too_many_arguments)] // a cylinder is position, span, radius and looks
    fn cylinder(
        &mut self,
        x: f32,
        z: f32,
        y0: f32,
        y1: f32,
        radius: f32,
        rgb: [u8; 3],
        material: Material,
    ) {
        let x = x.clamp(0.0, self.w);
        let z = z.clamp(0.0, self.d);
        let r = radius.min(x).min(self.w - x).min(z).min(self.d - z);
        let y0 = y0.clamp(0.0, self.h);
        let y1 = y1.clamp(0.0, self.h);
        if r.is_nan() || r <= 1e-4 || (y1 - y0).is_nan() || y1 - y0 <= 1e-4 {
            return;
        }
        let center = self.to_world(x, (y0 + y1) / 2.0, z);
        self.parts.push(Part {
            primitive: Primitive::Cylinder {
                center,
                half_height: (y1 - y0) / 2.0,
                radius: r,
            },
            instance: self.obj.instance,
            rgb,
            material,
        });
    }

    /// Four square legs of side `s` at the corners, from the floor to `top`.
    fn legs(&mut self, s: f32, top: f32, inset: f32, rgb: [u8; 3], material: Material) {
        let (w, d) = (self.w, self.d);
        for (x0, z0) in [
            (inset, inset),
            (w - inset - s, inset),
            (inset, d - inset - s),
            (w - inset - s, d - inset - s),
        ] {
            self.boxed([x0, 0.0, z0], [x0 + s, top, z0 + s], rgb, material);
        }
    }
}

/// Side of a leg for a piece of furniture of footprint `w × d` (metres).
fn leg_side(w: f32, d: f32) -> f32 {
    (w.min(d) * 0.08).clamp(0.02, 0.07)
}

/// The parts of one object (built from its category: a table is a top and four legs, a chair a
/// seat, a back and legs, a bed a frame, mattress and headboard, a lamp a base, a stem and a
/// shade, a sofa a base, back and arms, a TV a thin panel, a plant a pot and foliage, a fridge a
/// tall box with a handle...; unknown shapes fall back to one box). All parts stay inside the
/// object's `aabb()`; every part carries the object's instance id.
pub fn object_parts(obj: &ObjectSpec) -> Vec<Part> {
    let mut l = Local::new(obj);
    let (w, h, d) = (l.w, l.h, l.d);
    let c = obj.color.rgb;
    let m = obj.material;
    let dark = shade(c, 0.6);
    let light = shade(c, 1.2);
    use Material::*;
    match obj.category.as_str() {
        "table" | "dining_table" | "coffee_table" => {
            let t = (h * 0.12).clamp(0.02, 0.06);
            let s = leg_side(w, d);
            l.boxed([0.0, h - t, 0.0], [w, h, d], c, m);
            l.legs(s, h - t, s * 0.5, dark, m);
            if obj.category == "coffee_table" {
                // A lower shelf between the legs.
                l.boxed(
                    [s, h * 0.2, s],
                    [w - s, h * 0.2 + t * 0.6, d - s],
                    shade(c, 0.85),
                    m,
                );
            }
        }
        "desk" => {
            let t = (h * 0.06).clamp(0.02, 0.05);
            l.boxed([0.0, h - t, 0.0], [w, h, d], c, m);
            // A drawer pedestal on the left, two legs on the right.
            let pw = (w * 0.3).min(0.45);
            l.boxed([0.0, 0.0, 0.0], [pw, h - t, d - 0.01], dark, m);
            for k in 0..3 {
                let y0 = (h - t) * (k as f32 / 3.0) + 0.02;
                let y1 = (h - t) * ((k + 1) as f32 / 3.0) - 0.02;
                l.boxed([0.02, y0, d - 0.01], [pw - 0.02, y1, d], shade(c, 0.8), m);
            }
            let s = leg_side(w, d);
            l.boxed([w - s, 0.0, 0.0], [w, h - t, s], dark, m);
            l.boxed([w - s, 0.0, d - s], [w, h - t, d], dark, m);
        }
        "chair" => {
            let seat = (h * 0.5).min(0.47);
            let t = 0.05f32.min(h * 0.08);
            let s = leg_side(w, d);
            let back = (d * 0.12).clamp(0.03, 0.08);
            l.legs(s, seat - t, 0.0, dark, m);
            l.boxed([0.0, seat - t, 0.0], [w, seat, d], c, m);
            // The back rises at the back (local −z side).
            l.boxed([0.0, seat, 0.0], [w, h, back], shade(c, 0.9), m);
        }
        "office_chair" => {
            let r = w.min(d) / 2.0;
            let seat = (h * 0.48).min(0.5);
            l.cylinder(w / 2.0, d / 2.0, 0.0, 0.06, r, BLACK, Plastic);
            l.cylinder(w / 2.0, d / 2.0, 0.06, seat - 0.06, 0.03, METAL, Metal);
            // Insets scale with the footprint so a narrow chair keeps its seat and back.
            let (seat_x, back_x) = ((w * 0.05).min(0.03), (w * 0.1).min(0.06));
            let back_d = (d * 0.12).max(0.04).min(d * 0.5);
            l.boxed(
                [seat_x, seat - 0.08, (d * 0.1).min(0.05)],
                [w - seat_x, seat, d],
                c,
                m,
            );
            l.boxed(
                [back_x, seat, 0.0],
                [w - back_x, h, back_d],
                shade(c, 0.85),
                m,
            );
        }
        "sofa" | "armchair" => {
            let base = h * 0.25;
            let seat = h * 0.5;
            let back = (d * 0.25).clamp(0.1, 0.3);
            let arm = (w * 0.12).clamp(0.08, 0.22);
            l.boxed([0.0, 0.0, 0.0], [w, base, d], dark, m);
            l.boxed([arm, base, back], [w - arm, seat, d], light, m);
            l.boxed([0.0, base, 0.0], [w, h, back], c, m);
            l.boxed([0.0, base, back], [arm, h * 0.7, d], c, m);
            l.boxed([w - arm, base, back], [w, h * 0.7, d], c, m);
        }
        "bed" => {
            let frame = h * 0.35;
            let mattress = h * 0.6;
            let head = (d * 0.04).clamp(0.04, 0.08);
            l.boxed([0.0, 0.0, head], [w, frame, d], dark, Wood);
            l.boxed(
                [0.03, frame, head],
                [w - 0.03, mattress, d - 0.03],
                blend(c, WHITE, 0.8),
                Fabric,
            );
            // A duvet over the front two thirds.
            l.boxed(
                [0.02, mattress, head + (d - head) * 0.3],
                [w - 0.02, mattress + 0.04, d - 0.02],
                c,
                m,
            );
            l.boxed([0.0, 0.0, 0.0], [w, h, head], shade(c, 0.75), Wood);
        }
        "nightstand" | "dresser" | "cabinet" => {
            let plinth = (h * 0.06).min(0.06);
            let f = 0.015f32.min(d * 0.1);
            l.boxed([0.0, 0.0, 0.0], [w, plinth, d - f], dark, m);
            l.boxed([0.0, plinth, 0.0], [w, h, d - f], c, m);
            let rows = match obj.category.as_str() {
                "nightstand" => 2,
                "dresser" => 3,
                _ => 1,
            };
            let cols = if obj.category == "cabinet" { 2 } else { 1 };
            let gap = 0.015;
            for r in 0..rows {
                for k in 0..cols {
                    let x0 = w * k as f32 / cols as f32 + gap;
                    let x1 = w * (k + 1) as f32 / cols as f32 - gap;
                    let y0 = plinth + (h - plinth) * r as f32 / rows as f32 + gap;
                    let y1 = plinth + (h - plinth) * (r + 1) as f32 / rows as f32 - gap;
                    l.boxed([x0, y0, d - f], [x1, y1, d], shade(c, 1.1), m);
                }
            }
        }
        "wardrobe" => {
            let f = 0.02f32.min(d * 0.1);
            l.boxed([0.0, 0.0, 0.0], [w, h, d - f], c, m);
            l.boxed(
                [0.01, 0.02, d - f],
                [w / 2.0 - 0.005, h - 0.02, d],
                light,
                m,
            );
            l.boxed(
                [w / 2.0 + 0.005, 0.02, d - f],
                [w - 0.01, h - 0.02, d],
                light,
                m,
            );
            let hy = h * 0.5;
            l.boxed(
                [w / 2.0 - 0.06, hy - 0.1, d - f],
                [w / 2.0 - 0.04, hy + 0.1, d],
                METAL,
                Metal,
            );
            l.boxed(
                [w / 2.0 + 0.04, hy - 0.1, d - f],
                [w / 2.0 + 0.06, hy + 0.1, d],
                METAL,
                Metal,
            );
        }
        "bookshelf" => {
            let t = 0.02f32.min(w * 0.05);
            l.boxed([0.0, 0.0, 0.0], [t, h, d], c, m);
            l.boxed([w - t, 0.0, 0.0], [w, h, d], c, m);
            l.boxed([t, 0.0, 0.0], [w - t, h, t], dark, m);
            let shelves = ((h / 0.35).round() as i32).max(1);
            for k in 0..=shelves {
                let y = (h - t) * k as f32 / shelves as f32;
                l.boxed([t, y, t], [w - t, y + t, d], c, m);
            }
            // Rows of books on every other shelf, in two muted tones.
            for k in (0..shelves).step_by(2) {
                let y = (h - t) * k as f32 / shelves as f32 + t;
                let top = y + ((h - t) / shelves as f32 - t) * 0.75;
                l.boxed([t, y, t], [w * 0.5, top, d * 0.8], [120, 40, 40], Paper);
                l.boxed(
                    [w * 0.5, y, t],
                    [w - t - 0.05, top * 0.97, d * 0.8],
                    [40, 70, 110],
                    Paper,
                );
            }
        }
        "refrigerator" => {
            let f = 0.03f32.min(d * 0.1);
            l.boxed([0.0, 0.0, 0.0], [w, h, d - f], c, m);
            let split = h * 0.68;
            l.boxed(
                [0.01, 0.01, d - f],
                [w - 0.01, split - 0.01, d - f / 2.0],
                light,
                m,
            );
            l.boxed(
                [0.01, split + 0.01, d - f],
                [w - 0.01, h - 0.01, d - f / 2.0],
                light,
                m,
            );
            l.boxed(
                [w * 0.85, split - 0.5, d - f / 2.0],
                [w * 0.85 + 0.025, split - 0.1, d],
                METAL,
                Metal,
            );
            l.boxed(
                [w * 0.85, split + 0.08, d - f / 2.0],
                [w * 0.85 + 0.025, split + 0.35, d],
                METAL,
                Metal,
            );
        }
        "oven" | "dishwasher" | "washing_machine" | "clothes_dryer" | "microwave" => {
            let f = 0.02f32.min(d * 0.1);
            l.boxed([0.0, 0.0, 0.0], [w, h, d - f], c, m);
            let (x0, x1, y0, y1) = match obj.category.as_str() {
                "microwave" => (w * 0.06, w * 0.7, h * 0.15, h * 0.85),
                "washing_machine" | "clothes_dryer" => (w * 0.2, w * 0.8, h * 0.2, h * 0.7),
                "oven" => (w * 0.08, w * 0.92, h * 0.12, h * 0.72),
                _ => (w * 0.04, w * 0.96, h * 0.05, h * 0.85),
            };
            let window = if obj.category == "dishwasher" {
                shade(c, 0.9)
            } else {
                BLACK
            };
            let wm = if obj.category == "dishwasher" {
                m
            } else {
                Glass
            };
            l.boxed([x0, y0, d - f], [x1, y1, d], window, wm);
            // A control strip / handle.
            if obj.category == "microwave" {
                l.boxed(
                    [w * 0.75, h * 0.2, d - f],
                    [w * 0.95, h * 0.8, d],
                    dark,
                    Plastic,
                );
            } else {
                l.boxed(
                    [w * 0.1, h * 0.86, d - f],
                    [w * 0.9, h * 0.96, d],
                    dark,
                    Metal,
                );
            }
        }
        "kitchen_counter" | "kitchen_island" => {
            let top = (h * 0.05).clamp(0.02, 0.05);
            let toe = (h * 0.1).min(0.1);
            let f = 0.02f32.min(d * 0.1);
            l.boxed([0.0, 0.0, 0.0], [w, toe, d - 0.06], BLACK, Plastic);
            l.boxed([0.0, toe, 0.0], [w, h - top, d - f], c, m);
            let doors = ((w / 0.6).round() as i32).max(1);
            for k in 0..doors {
                let x0 = w * k as f32 / doors as f32 + 0.01;
                let x1 = w * (k + 1) as f32 / doors as f32 - 0.01;
                l.boxed(
                    [x0, toe + 0.01, d - f],
                    [x1, h - top - 0.01, d],
                    shade(c, 1.08),
                    m,
                );
            }
            l.boxed([0.0, h - top, 0.0], [w, h, d], [200, 198, 190], Stone);
        }
        "sink" => {
            let basin = (h * 0.2).min(0.18);
            let rim = (w.min(d) * 0.1).clamp(0.02, 0.06);
            l.boxed([0.0, 0.0, 0.0], [w, h - basin, d], c, m);
            let white = blend(c, WHITE, 0.7);
            l.boxed(
                [rim, h - basin, rim],
                [w - rim, h - basin + 0.02, d - rim],
                shade(white, 0.85),
                Ceramic,
            );
            l.boxed([0.0, h - basin, 0.0], [w, h, rim], white, Ceramic);
            l.boxed([0.0, h - basin, d - rim], [w, h, d], white, Ceramic);
            l.boxed([0.0, h - basin, rim], [rim, h, d - rim], white, Ceramic);
            l.boxed([w - rim, h - basin, rim], [w, h, d - rim], white, Ceramic);
        }
        "toilet" => {
            let tank = (d * 0.25).clamp(0.1, 0.25);
            let bowl_top = h * 0.5;
            l.boxed([0.0, bowl_top * 0.9, 0.0], [w, h, tank], c, m);
            let r = (w / 2.0).min((d - tank) / 2.0);
            l.cylinder(w / 2.0, d - r, 0.0, bowl_top - 0.03, r * 0.85, c, m);
            l.boxed(
                [w / 2.0 - r, bowl_top - 0.03, tank],
                [w / 2.0 + r, bowl_top, d],
                light,
                Plastic,
            );
        }
        "bathtub" => {
            let wall = (w.min(d) * 0.08).clamp(0.04, 0.1);
            l.boxed([0.0, 0.0, 0.0], [w, h * 0.3, d], c, m);
            l.boxed([0.0, h * 0.3, 0.0], [w, h, wall], c, m);
            l.boxed([0.0, h * 0.3, d - wall], [w, h, d], c, m);
            l.boxed([0.0, h * 0.3, wall], [wall, h, d - wall], c, m);
            l.boxed([w - wall, h * 0.3, wall], [w, h, d - wall], c, m);
        }
        "shower" => {
            let tray = (h * 0.05).min(0.08);
            l.boxed([0.0, 0.0, 0.0], [w, tray, d], c, m);
            l.boxed([0.0, tray, d * 0.4], [0.015, h * 0.95, d], GLASS, Glass);
            l.boxed(
                [w * 0.45, h * 0.85, 0.0],
                [w * 0.55, h * 0.88, d * 0.25],
                METAL,
                Metal,
            );
        }
        "mirror" | "picture" | "clock" => {
            let frame = (w.min(h) * 0.08).clamp(0.01, 0.05);
            let back = d * 0.6;
            l.boxed([0.0, 0.0, 0.0], [w, h, back], c, m);
            let inner = match obj.category.as_str() {
                "mirror" => (GLASS, Glass),
                "clock" => (WHITE, Plastic),
                _ => (blend(c, [200, 170, 120], 0.6), Paper),
            };
            l.boxed(
                [frame, frame, back],
                [w - frame, h - frame, d],
                inner.0,
                inner.1,
            );
            if obj.category == "clock" {
                l.boxed(
                    [w / 2.0 - 0.006, h / 2.0, back],
                    [w / 2.0 + 0.006, h - frame * 1.5, d],
                    BLACK,
                    Metal,
                );
            }
        }
        "tv" | "monitor" => {
            if obj.category == "monitor" {
                let screen_d = (d * 0.25).min(0.04);
                l.boxed([w * 0.3, 0.0, 0.0], [w * 0.7, 0.02, d], dark, Plastic);
                l.boxed(
                    [w * 0.47, 0.02, d * 0.4],
                    [w * 0.53, h * 0.3, d * 0.5],
                    dark,
                    Plastic,
                );
                l.boxed(
                    [0.0, h * 0.3, d - screen_d],
                    [w, h, d - screen_d * 0.4],
                    c,
                    m,
                );
                l.boxed(
                    [0.015, h * 0.3 + 0.015, d - screen_d * 0.4],
                    [w - 0.015, h - 0.015, d],
                    BLACK,
                    Glass,
                );
            } else {
                let body = d * 0.6;
                l.boxed([0.0, 0.0, 0.0], [w, h, body], c, m);
                let b = (w.min(h) * 0.03).clamp(0.01, 0.03);
                l.boxed([b, b, body], [w - b, h - b, d], BLACK, Glass);
            }
        }
        "towel" => {
            l.boxed([0.0, 0.0, 0.0], [w, h, d], c, m);
            l.boxed([0.0, h * 0.1, 0.0], [w, h * 0.16, d], shade(c, 0.8), m);
        }
        "fireplace" => {
            l.boxed([0.0, 0.0, 0.0], [w, h * 0.9, d * 0.9], c, m);
            l.boxed([w * 0.2, 0.0, d * 0.9], [w * 0.8, h * 0.6, d], BLACK, Stone);
            l.boxed([0.0, h * 0.9, 0.0], [w, h, d], shade(c, 0.8), Wood);
        }
        "radiator" => {
            let fins = ((w / 0.08).round() as i32).max(2);
            let pitch = w / fins as f32;
            l.boxed([0.0, h * 0.1, 0.0], [w, h * 0.15, d * 0.5], c, Metal);
            for k in 0..fins {
                let x0 = pitch * k as f32 + pitch * 0.15;
                l.boxed(
                    [x0, 0.05f32.min(h * 0.1), 0.0],
                    [x0 + pitch * 0.7, h, d],
                    c,
                    Metal,
                );
            }
        }
        "piano" => {
            let body = d * 0.55;
            let keys = h * 0.6;
            l.boxed([0.0, 0.0, 0.0], [w, h, body], c, m);
            l.boxed([0.0, keys - 0.08, body], [w, keys, d], c, m);
            l.boxed(
                [0.05, keys, body],
                [w - 0.05, keys + 0.02, d],
                WHITE,
                Plastic,
            );
            l.boxed(
                [0.05, keys + 0.02, body],
                [w - 0.05, keys + 0.04, body + (d - body) * 0.4],
                BLACK,
                Plastic,
            );
            l.boxed([0.0, 0.0, d - 0.05], [0.05, keys - 0.08, d], dark, m);
            l.boxed([w - 0.05, 0.0, d - 0.05], [w, keys - 0.08, d], dark, m);
        }
        "printer" | "coffee_machine" => {
            l.boxed([0.0, 0.0, 0.0], [w, h * 0.8, d], c, m);
            l.boxed(
                [w * 0.1, h * 0.8, 0.0],
                [w * 0.9, h, d * 0.7],
                shade(c, 0.85),
                m,
            );
            l.boxed(
                [w * 0.2, h * 0.3, d * 0.97],
                [w * 0.8, h * 0.45, d],
                BLACK,
                Plastic,
            );
        }
        "book" => {
            l.boxed([0.0, 0.0, 0.0], [w, h, d], c, m);
            l.boxed(
                [w * 0.04, h * 0.1, d * 0.04],
                [w, h * 0.9, d],
                blend(c, WHITE, 0.85),
                Paper,
            );
        }
        "plant" => {
            let r = w.min(d) / 2.0;
            let pot = h * 0.35;
            l.cylinder(w / 2.0, d / 2.0, 0.0, pot, r * 0.6, TERRACOTTA, Ceramic);
            l.cylinder(
                w / 2.0,
                d / 2.0,
                pot,
                h * 0.55,
                r * 0.25,
                shade(c, 0.5),
                Wood,
            );
            l.cylinder(w / 2.0, d / 2.0, h * 0.45, h, r, c, Fabric);
        }
        "vase" => {
            let r = w.min(d) / 2.0;
            l.cylinder(w / 2.0, d / 2.0, 0.0, h * 0.7, r, c, m);
            l.cylinder(w / 2.0, d / 2.0, h * 0.7, h, r * 0.55, light, m);
        }
        "lamp" => {
            let r = w.min(d) / 2.0;
            l.cylinder(
                w / 2.0,
                d / 2.0,
                0.0,
                (h * 0.05).max(0.02),
                r * 0.6,
                dark,
                m,
            );
            l.cylinder(
                w / 2.0,
                d / 2.0,
                0.0,
                h * 0.65,
                (r * 0.08).max(0.01),
                METAL,
                Metal,
            );
            l.cylinder(
                w / 2.0,
                d / 2.0,
                h * 0.6,
                h,
                r,
                blend(c, WHITE, 0.5),
                Fabric,
            );
        }
        "trash_can" => {
            let r = w.min(d) / 2.0;
            l.cylinder(w / 2.0, d / 2.0, 0.0, h * 0.92, r * 0.92, c, m);
            l.cylinder(w / 2.0, d / 2.0, h * 0.92, h, r, dark, m);
        }
        "toilet_paper" => {
            let r = w.min(d) / 2.0;
            l.cylinder(w / 2.0, d / 2.0, 0.0, h, r, WHITE, Paper);
        }
        "rug" => {
            l.boxed([0.0, 0.0, 0.0], [w, h, d], c, m);
        }
        "pillow" => {
            l.boxed([0.0, 0.0, 0.0], [w, h, d], light, m);
        }
        "stairs" => {
            let steps = ((h / 0.18).round() as i32).max(2);
            let rise = h / steps as f32;
            let run = d / steps as f32;
            for k in 0..steps {
                let rgb = if k % 2 == 0 { c } else { shade(c, 0.92) };
                l.boxed(
                    [0.0, rise * k as f32, 0.0],
                    [w, rise * (k + 1) as f32, d - run * k as f32],
                    rgb,
                    m,
                );
            }
        }
        "exercise_bike" => {
            l.boxed([w * 0.3, 0.0, 0.0], [w * 0.7, 0.06, d], dark, Metal);
            l.boxed([w * 0.4, 0.06, d * 0.2], [w * 0.6, h * 0.6, d * 0.3], c, m);
            l.boxed(
                [w * 0.3, h * 0.6, d * 0.1],
                [w * 0.7, h * 0.66, d * 0.4],
                BLACK,
                Leather,
            );
            l.boxed(
                [w * 0.45, 0.06, d * 0.55],
                [w * 0.55, h * 0.45, d * 0.85],
                dark,
                Metal,
            );
            l.boxed([w * 0.42, 0.06, d * 0.8], [w * 0.58, h, d * 0.9], c, m);
            l.boxed([0.0, h * 0.93, d * 0.8], [w, h, d * 0.9], BLACK, Plastic);
        }
        _ => {
            l.boxed([0.0, 0.0, 0.0], [w, h, d], c, m);
        }
    }
    if l.parts.is_empty() {
        // Degenerate proportions clamped every piece away: keep the object visible as one box.
        l.boxed([0.0, 0.0, 0.0], [w, h, d], c, m);
    }
    l.parts
}
