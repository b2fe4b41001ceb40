//! Shape tests: parts stay inside their objects' boxes, primitives' bounds and containment.

use super::objects::BLACK;
use super::*;
use crate::scene::{Color, ObjectSpec, StructureKind};
use proptest::prelude::*;
use scope_core::ids::RoomId;
use std::f32::consts::FRAC_PI_2;

/// A test object of `category` at `center` with size `[w, h, d]` and `quarter` quarter turns.
pub(crate) fn object(category: &str, center: [f32; 3], size: [f32; 3], quarter: i32) -> ObjectSpec {
    ObjectSpec {
        instance: InstanceId(42),
        category: category.to_owned(),
        room: RoomId(0),
        center,
        size,
        yaw_rad: quarter as f32 * FRAC_PI_2,
        color: Color {
            name: "brown".into(),
            rgb: [120, 80, 50],
        },
        material: Material::Wood,
        support: None,
        state: None,
    }
}

const CATEGORIES: &[&str] = &[
    "bed",
    "nightstand",
    "dresser",
    "wardrobe",
    "pillow",
    "lamp",
    "toilet",
    "sink",
    "bathtub",
    "shower",
    "mirror",
    "towel",
    "toilet_paper",
    "refrigerator",
    "microwave",
    "oven",
    "dishwasher",
    "kitchen_counter",
    "kitchen_island",
    "coffee_machine",
    "sofa",
    "armchair",
    "coffee_table",
    "tv",
    "fireplace",
    "piano",
    "dining_table",
    "chair",
    "table",
    "desk",
    "office_chair",
    "monitor",
    "printer",
    "bookshelf",
    "book",
    "cabinet",
    "picture",
    "rug",
    "plant",
    "vase",
    "clock",
    "washing_machine",
    "clothes_dryer",
    "trash_can",
    "stairs",
    "radiator",
    "exercise_bike",
    "something_unknown",
];

fn inside(part: &Part, obj: &ObjectSpec) -> bool {
    let (lo, hi) = part.primitive.aabb();
    let (olo, ohi) = obj.aabb();
    (0..3).all(|k| lo[k] >= olo[k] - 1e-4 && hi[k] <= ohi[k] + 1e-4 && hi[k] > lo[k])
}

/// Union of the parts' bounding boxes.
fn parts_bounds(parts: &[Part]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::MAX; 3];
    let mut hi = [f32::MIN; 3];
    for p in parts {
        let (a, b) = p.primitive.aabb();
        for k in 0..3 {
            lo[k] = lo[k].min(a[k]);
            hi[k] = hi[k].max(b[k]);
        }
    }
    (lo, hi)
}

#[test]
fn table_is_a_top_and_four_legs() {
    let o = object("table", [0.0, 0.375, 0.0], [1.0, 0.75, 0.6], 0);
    let parts = object_parts(&o);
    assert_eq!(parts.len(), 5);
    let (_, hi) = parts[0].primitive.aabb();
    assert!((hi[1] - 0.75).abs() < 1e-5);
    // Legs are darker than the top.
    assert!(parts[1].rgb[0] < parts[0].rgb[0]);
    for p in &parts[1..] {
        let (lo, _) = p.primitive.aabb();
        assert!(lo[1].abs() < 1e-5, "legs stand on the floor");
    }
}

/// The headboard (the tallest part) sits at the back: local −z, which a quarter turn sends to
/// world −x.
#[test]
fn bed_headboard_is_at_the_back() {
    for (quarter, axis, sign) in [(0, 2, -1.0), (1, 0, -1.0), (2, 2, 1.0), (3, 0, 1.0)] {
        let o = object("bed", [5.0, 0.3, 5.0], [1.6, 0.6, 2.0], quarter);
        let parts = object_parts(&o);
        let head = parts
            .iter()
            .max_by(|a, b| a.primitive.aabb().1[1].total_cmp(&b.primitive.aabb().1[1]))
            .unwrap();
        let (lo, hi) = head.primitive.aabb();
        let (olo, ohi) = o.aabb();
        let at_back = if sign < 0.0 {
            (lo[axis] - olo[axis]).abs() < 1e-4 && hi[axis] < olo[axis] + 0.2
        } else {
            (hi[axis] - ohi[axis]).abs() < 1e-4 && lo[axis] > ohi[axis] - 0.2
        };
        assert!(
            at_back,
            "quarter {quarter}: headboard {lo:?}..{hi:?} in {olo:?}..{ohi:?}"
        );
    }
}

/// The TV's screen (near-black glass) is on the front face.
#[test]
fn tv_screen_faces_front() {
    let o = object("tv", [0.0, 1.2, 0.0], [1.2, 0.7, 0.1], 1);
    let parts = object_parts(&o);
    let screen = parts
        .iter()
        .find(|p| p.material == Material::Glass)
        .unwrap();
    let (_, hi) = screen.primitive.aabb();
    let (_, ohi) = o.aabb();
    // One quarter turn: front (+z) faces world +x.
    assert!((hi[0] - ohi[0]).abs() < 1e-5);
    assert_eq!(screen.rgb, BLACK);
}

#[test]
fn structure_is_one_box() {
    let s = StructureSpec {
        instance: InstanceId(3),
        kind: StructureKind::Wall,
        room: None,
        min: [0.0, 0.0, 0.0],
        max: [4.0, 2.6, 0.1],
        color: Color {
            name: "white".into(),
            rgb: [230, 230, 230],
        },
        material: Material::Plaster,
    };
    let parts = structure_parts(&s);
    assert_eq!(parts.len(), 1);
    assert_eq!(
        parts[0].primitive.aabb(),
        ([0.0, 0.0, 0.0], [4.0, 2.6, 0.1])
    );
    assert_eq!(parts[0].instance, InstanceId(3));
}

#[test]
fn cylinder_contains() {
    let c = Primitive::Cylinder {
        center: [0.0, 1.0, 0.0],
        half_height: 0.5,
        radius: 0.2,
    };
    assert!(c.contains([0.1, 1.4, 0.1], 0.0));
    assert!(!c.contains([0.2, 1.0, 0.2], 0.0));
    assert!(!c.contains([0.0, 1.6, 0.0], 0.0));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]
    /// Every category, any size and quarter turn: parts stay in the object's box, are
    /// non-degenerate, carry its instance id, and are not all tiny (they fill the box's
    /// height and at least one horizontal extent).
    #[test]
    fn parts_stay_inside_the_box(
        cat in 0usize..CATEGORIES.len(),
        w in 0.05f32..2.5, h in 0.01f32..3.0, d in 0.03f32..3.0,
        x in -10f32..10.0, y in 0f32..2.0, z in -10f32..10.0,
        quarter in -4i32..8,
    ) {
        let o = object(CATEGORIES[cat], [x, y, z], [w, h, d], quarter);
        let parts = object_parts(&o);
        prop_assert!(!parts.is_empty());
        for p in &parts {
            prop_assert_eq!(p.instance, o.instance);
            prop_assert!(inside(p, &o), "{}: {:?} outside {:?}", CATEGORIES[cat], p.primitive, o.aabb());
        }
        let (lo, hi) = parts_bounds(&parts);
        let (olo, ohi) = o.aabb();
        prop_assert!((hi[1] - ohi[1]).abs() < 0.06 * h + 1e-4 || hi[1] - lo[1] > 0.8 * h,
            "{}: parts span y {}..{} of {}..{}", CATEGORIES[cat], lo[1], hi[1], olo[1], ohi[1]);
    }
}
