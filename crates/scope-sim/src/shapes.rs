//! How each object and structural element of a [`SceneSpec`] is built from solid primitives.
//!
//! The renderer's ray-cast world, the navigable grid and the glTF exporter all derive their
//! geometry from here, so the three always agree. A [`Part`] is one world-aligned primitive (an
//! axis-aligned box or a vertical cylinder, metres, habitat frame y-up) with the instance id,
//! albedo and material of the thing it belongs to.
//!
//! Objects are modelled per category in their own frame — local x is the width, y the height, z
//! the depth, the front faces local +z — from the bottom-back-left corner of their bounding box,
//! then turned by the object's yaw (a multiple of π/2, so boxes stay axis-aligned) and placed at
//! the object's centre. Every part is clamped into the object's [`ObjectSpec::aabb`](crate::scene::ObjectSpec::aabb), so nothing
//! pokes out of the box the generator reserved. Parts carry shades of the object's colour (legs
//! darker, mattresses white-ish, lamp shades lighter, screens near-black) so objects read well in
//! renders. Unknown categories fall back to one box.

use crate::scene::{Material, SceneSpec, StructureSpec};
use scope_core::ids::InstanceId;

/// A world-aligned solid primitive (metres, habitat frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Primitive {
    /// Axis-aligned box.
    Box {
        /// Centre (metres, habitat frame).
        center: [f32; 3],
        /// Half of the size along x, y, z (metres, all positive).
        half_extents: [f32; 3],
    },
    /// Vertical cylinder (axis along +y).
    Cylinder {
        /// Centre of the axis segment (metres, habitat frame).
        center: [f32; 3],
        /// Half of the height along y (metres).
        half_height: f32,
        /// Radius in the x-z plane (metres).
        radius: f32,
    },
}

impl Primitive {
    /// The world-aligned bounding box `(min, max)` (metres).
    pub fn aabb(&self) -> ([f32; 3], [f32; 3]) {
        let (c, h) = match *self {
            Primitive::Box {
                center,
                half_extents,
            } => (center, half_extents),
            Primitive::Cylinder {
                center,
                half_height,
                radius,
            } => (center, [radius, half_height, radius]),
        };
        (
            [c[0] - h[0], c[1] - h[1], c[2] - h[2]],
            [c[0] + h[0], c[1] + h[1], c[2] + h[2]],
        )
    }

    /// Whether the point `p` (metres) lies inside or on the primitive, with a tolerance `eps_m`
    /// (metres).
    pub fn contains(&self, p: [f32; 3], eps_m: f32) -> bool {
        match *self {
            Primitive::Box {
                center,
                half_extents,
            } => (0..3).all(|k| (p[k] - center[k]).abs() <= half_extents[k] + eps_m),
            Primitive::Cylinder {
                center,
                half_height,
                radius,
            } => {
                let dx = p[0] - center[0];
                let dz = p[2] - center[2];
                (p[1] - center[1]).abs() <= half_height + eps_m
                    && (dx * dx + dz * dz).sqrt() <= radius + eps_m
            }
        }
    }
}

/// One coloured piece of an object or of the structure.
#[derive(Clone, Debug, PartialEq)]
pub struct Part {
    /// The solid (metres, habitat frame).
    pub primitive: Primitive,
    /// The instance id of the object or structural element it belongs to.
    pub instance: InstanceId,
    /// sRGB albedo.
    pub rgb: [u8; 3],
    /// Surface material (selects the procedural texture).
    pub material: Material,
}

mod objects;
pub use objects::object_parts;

/// The parts of one structural element (one box).
pub fn structure_parts(s: &StructureSpec) -> Vec<Part> {
    let center = [
        (s.min[0] + s.max[0]) / 2.0,
        (s.min[1] + s.max[1]) / 2.0,
        (s.min[2] + s.max[2]) / 2.0,
    ];
    let half_extents = [
        ((s.max[0] - s.min[0]) / 2.0).abs(),
        ((s.max[1] - s.min[1]) / 2.0).abs(),
        ((s.max[2] - s.min[2]) / 2.0).abs(),
    ];
    vec![Part {
        primitive: Primitive::Box {
            center,
            half_extents,
        },
        instance: s.instance,
        rgb: s.color.rgb,
        material: s.material,
    }]
}

/// Every part of the scene: structure then objects.
pub fn scene_parts(scene: &SceneSpec) -> Vec<Part> {
    let mut parts = Vec::new();
    for s in &scene.structure {
        parts.extend(structure_parts(s));
    }
    for o in &scene.objects {
        parts.extend(object_parts(o));
    }
    parts
}

#[cfg(test)]
pub(crate) mod tests;
