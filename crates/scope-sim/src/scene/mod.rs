//! Procedural houses.
//!
//! A [`SceneSpec`] is the complete, serialisable description of one house: its rooms, its
//! structure (floors, ceilings, walls with door gaps) and its objects (furniture on the floor,
//! small objects on receptacles, things on walls). It is plain data — JSON on disk, deterministic
//! per seed when generated ([`generate::generate`]) — and everything else (the ray-cast world, the
//! navigable grid, the glTF export, the episodes) is derived from it.
//!
//! Frames and units: habitat frame (metres, y up), the floor at `floor_y`; a footprint
//! [`Rect`] is in the floor plane as `(x, z)`.

pub mod furnish;
pub mod generate;
pub mod layout;
pub mod palette;
pub mod priors;

use scope_core::ids::{InstanceId, RoomId, SceneId};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The version written in [`SceneSpec::format_version`]; loading any other version is an error.
pub const SCENE_FORMAT_VERSION: u32 = 1;

/// The largest house a scene may describe: its bounds span at most this along x and z, and its
/// walls are at most this high (metres). Object geometry is built in parts whose number grows
/// with the object's size (cabinet doors, shelves, radiator fins, steps), so without a bound a
/// scene file with one huge object would take hours to load.
pub const MAX_SCENE_EXTENT_M: f32 = 1000.0;

/// How far (metres) a room or an object may stick out of the house's bounds, or an object out
/// of the space between floor and ceiling, before the scene is refused (f32 rounding).
const CONTAINMENT_TOLERANCE_M: f32 = 0.01;

/// Errors reading or validating a scene file.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not a valid scene: JSON syntax, a wrong type or a missing key, with its path
    /// inside the document.
    #[error("{path}: field `{field}`: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The JSON path of the offending field (e.g. `objects[3].category`).
        field: String,
        /// What is wrong.
        message: String,
    },
    /// The document parsed but breaks a rule (unknown category, degenerate box, bad version...).
    #[error("{path}: {field}: {message}")]
    Invalid {
        /// The file (or `<memory>`).
        path: String,
        /// The offending field.
        field: String,
        /// The rule it breaks.
        message: String,
    },
}

/// An axis-aligned rectangle on the floor plane, `(x, z)` in metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rect {
    /// Smallest `(x, z)` corner (metres).
    pub min: [f32; 2],
    /// Largest `(x, z)` corner (metres).
    pub max: [f32; 2],
}

impl Rect {
    /// Width along x (metres).
    pub fn width(&self) -> f32 {
        self.max[0] - self.min[0]
    }
    /// Depth along z (metres).
    pub fn depth(&self) -> f32 {
        self.max[1] - self.min[1]
    }
    /// Area (m²).
    pub fn area(&self) -> f32 {
        self.width() * self.depth()
    }
    /// Centre `(x, z)` (metres).
    pub fn center(&self) -> [f32; 2] {
        [
            (self.min[0] + self.max[0]) / 2.0,
            (self.min[1] + self.max[1]) / 2.0,
        ]
    }
    /// Whether `(x, z)` lies inside (borders included).
    pub fn contains(&self, x: f32, z: f32) -> bool {
        x >= self.min[0] && x <= self.max[0] && z >= self.min[1] && z <= self.max[1]
    }
}

/// The eight room types of the HM3D priors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoomType {
    /// Bedroom.
    Bedroom,
    /// Office / study.
    Office,
    /// Living room.
    LivingRoom,
    /// Bathroom.
    Bathroom,
    /// Kitchen.
    Kitchen,
    /// Laundry room.
    LaundryRoom,
    /// Hallway / corridor.
    Hallway,
    /// Dining room.
    DiningRoom,
}

impl RoomType {
    /// All room types, in the priors' order.
    pub const ALL: [RoomType; 8] = [
        RoomType::Bedroom,
        RoomType::Office,
        RoomType::LivingRoom,
        RoomType::Bathroom,
        RoomType::Kitchen,
        RoomType::LaundryRoom,
        RoomType::Hallway,
        RoomType::DiningRoom,
    ];

    /// The priors' key (`living_room`).
    pub fn key(self) -> &'static str {
        match self {
            RoomType::Bedroom => "bedroom",
            RoomType::Office => "office",
            RoomType::LivingRoom => "living_room",
            RoomType::Bathroom => "bathroom",
            RoomType::Kitchen => "kitchen",
            RoomType::LaundryRoom => "laundry_room",
            RoomType::Hallway => "hallway",
            RoomType::DiningRoom => "dining_room",
        }
    }

    /// Human wording (`living room`), for descriptions and questions.
    pub fn words(self) -> &'static str {
        match self {
            RoomType::LivingRoom => "living room",
            RoomType::LaundryRoom => "laundry room",
            RoomType::DiningRoom => "dining room",
            other => other.key(),
        }
    }

    /// Parses a priors key.
    pub fn from_key(key: &str) -> Option<RoomType> {
        RoomType::ALL.into_iter().find(|r| r.key() == key)
    }
}

/// Surface materials; they pick the procedural texture and appear in descriptions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Material {
    /// Wood (grain stripes).
    Wood,
    /// Metal (fine brushed lines).
    Metal,
    /// Fabric (woven noise).
    Fabric,
    /// Leather (soft noise).
    Leather,
    /// Ceramic / porcelain (faint tiles).
    Ceramic,
    /// Glass (smooth).
    Glass,
    /// Plastic (smooth).
    Plastic,
    /// Stone / marble (veins).
    Stone,
    /// Paper / cardboard (fibres).
    Paper,
    /// Painted plaster (walls, ceilings).
    Plaster,
    /// Floor tiles (checker).
    Tile,
    /// Carpet (dense noise).
    Carpet,
}

impl Material {
    /// Every material, in declaration order (`m as usize` indexes it).
    pub const ALL: [Material; 12] = [
        Material::Wood,
        Material::Metal,
        Material::Fabric,
        Material::Leather,
        Material::Ceramic,
        Material::Glass,
        Material::Plastic,
        Material::Stone,
        Material::Paper,
        Material::Plaster,
        Material::Tile,
        Material::Carpet,
    ];

    /// The material's name as a noun (`wood`, `tile`...), for answers ("Wood").
    pub fn noun(self) -> &'static str {
        match self {
            Material::Wood => "wood",
            Material::Tile => "tile",
            Material::Carpet => "carpet",
            other => other.adjective(),
        }
    }

    /// The word used in descriptions (`wooden`, `metal`...).
    pub fn adjective(self) -> &'static str {
        match self {
            Material::Wood => "wooden",
            Material::Metal => "metal",
            Material::Fabric => "fabric",
            Material::Leather => "leather",
            Material::Ceramic => "ceramic",
            Material::Glass => "glass",
            Material::Plastic => "plastic",
            Material::Stone => "stone",
            Material::Paper => "paper",
            Material::Plaster => "plaster",
            Material::Tile => "tiled",
            Material::Carpet => "carpeted",
        }
    }
}

/// A named colour: the name is what descriptions and answers say, `rgb` is what is rendered.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Color {
    /// Colour name (`white`, `dark brown`...).
    pub name: String,
    /// sRGB albedo.
    pub rgb: [u8; 3],
}

/// The kinds of structural element.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StructureKind {
    /// A room's floor slab.
    Floor,
    /// A room's ceiling slab.
    Ceiling,
    /// A wall segment (walls have gaps where doors are).
    Wall,
    /// The lintel above a door gap.
    DoorFrame,
}

impl StructureKind {
    /// The category name the instance channel and detectors use (`wall`, `floor`, `ceiling`,
    /// `door`): background classes that detection skips.
    pub fn category(self) -> &'static str {
        match self {
            StructureKind::Floor => "floor",
            StructureKind::Ceiling => "ceiling",
            StructureKind::Wall => "wall",
            StructureKind::DoorFrame => "door",
        }
    }
}

/// One axis-aligned structural box.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StructureSpec {
    /// Instance id (non-zero, unique in the scene).
    pub instance: InstanceId,
    /// What it is.
    pub kind: StructureKind,
    /// The room it belongs to (walls between two rooms name one of them).
    pub room: Option<RoomId>,
    /// Smallest corner (metres, habitat frame).
    pub min: [f32; 3],
    /// Largest corner (metres, habitat frame).
    pub max: [f32; 3],
    /// Albedo.
    pub color: Color,
    /// Material (texture).
    pub material: Material,
}

/// A door gap in a wall between two rooms (or a room and the hallway).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DoorSpec {
    /// The two rooms it joins.
    pub rooms: [RoomId; 2],
    /// Centre of the gap on the floor `(x, z)` (metres).
    pub center: [f32; 2],
    /// Gap width (metres).
    pub width_m: f32,
    /// Whether the wall runs along x (the door is crossed along z) or along z.
    pub wall_along_x: bool,
}

/// One room.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RoomSpec {
    /// Index in [`SceneSpec::rooms`].
    pub id: RoomId,
    /// Room type.
    pub room_type: RoomType,
    /// Floor footprint, wall centre-lines (metres).
    pub rect: Rect,
}

/// One object: furniture, an appliance, a small object or a wall-mounted item.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectSpec {
    /// Instance id (non-zero, unique in the scene).
    pub instance: InstanceId,
    /// Category in the priors' vocabulary (`kitchen_counter`, `tv`...).
    pub category: String,
    /// The room it is in.
    pub room: RoomId,
    /// Centre of its bounding box (metres, habitat frame).
    pub center: [f32; 3],
    /// Size in its own frame: width (local x), height (y), depth (local z), metres.
    pub size: [f32; 3],
    /// Rotation about +y (radians), a multiple of π/2 so the bounding box stays axis-aligned;
    /// the object's front faces its local +z.
    pub yaw_rad: f32,
    /// Colour.
    pub color: Color,
    /// Material.
    pub material: Material,
    /// The receptacle it stands on (small objects) or `None` (floor, wall).
    pub support: Option<InstanceId>,
    /// A visible state for A-EQA state questions (`on`/`off` for lamps and screens,
    /// `open`/`closed` for appliances and wardrobes), when the category has one.
    pub state: Option<String>,
}

impl ObjectSpec {
    /// Whether the yaw swaps the x and z extents (a quarter turn, odd multiple of π/2).
    pub fn is_quarter_turned(&self) -> bool {
        let q = (self.yaw_rad / std::f32::consts::FRAC_PI_2).round() as i64;
        q.rem_euclid(2) == 1
    }

    /// Full world-aligned extents (metres: x, y, z).
    pub fn world_extent(&self) -> [f32; 3] {
        let [w, h, d] = self.size;
        if self.is_quarter_turned() {
            [d, h, w]
        } else {
            [w, h, d]
        }
    }

    /// World-aligned bounding box `(min, max)` (metres).
    pub fn aabb(&self) -> ([f32; 3], [f32; 3]) {
        let e = self.world_extent();
        let c = self.center;
        (
            [c[0] - e[0] / 2.0, c[1] - e[1] / 2.0, c[2] - e[2] / 2.0],
            [c[0] + e[0] / 2.0, c[1] + e[1] / 2.0, c[2] + e[2] / 2.0],
        )
    }

    /// Human name of the category (`kitchen counter`).
    pub fn category_words(&self) -> String {
        self.category.replace('_', " ")
    }
}

/// A whole house.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneSpec {
    /// [`SCENE_FORMAT_VERSION`].
    pub format_version: u32,
    /// Scene name (`gen-<seed>` for generated houses).
    pub scene_id: SceneId,
    /// The seed it was generated from.
    pub seed: u64,
    /// Floor height (metres; 0 for generated houses).
    pub floor_y: f32,
    /// Wall height (metres).
    pub wall_height_m: f32,
    /// Footprint of the whole house (metres).
    pub bounds: Rect,
    /// Rooms.
    pub rooms: Vec<RoomSpec>,
    /// Door gaps.
    pub doors: Vec<DoorSpec>,
    /// Floors, ceilings, walls, door frames.
    pub structure: Vec<StructureSpec>,
    /// Objects.
    pub objects: Vec<ObjectSpec>,
}

impl SceneSpec {
    /// Floor area of all rooms (m²).
    pub fn floor_area_m2(&self) -> f32 {
        self.rooms.iter().map(|r| r.rect.area()).sum()
    }

    /// The object with this instance id.
    pub fn object(&self, id: InstanceId) -> Option<&ObjectSpec> {
        self.objects.iter().find(|o| o.instance == id)
    }

    /// The room with this id.
    pub fn room(&self, id: RoomId) -> Option<&RoomSpec> {
        self.rooms.get(id.0 as usize)
    }

    /// The room whose footprint contains `(x, z)`.
    pub fn room_at(&self, x: f32, z: f32) -> Option<&RoomSpec> {
        self.rooms.iter().find(|r| r.rect.contains(x, z))
    }

    /// The category of any instance id (objects and structure); `None` for 0 or unknown ids.
    pub fn category_of(&self, id: InstanceId) -> Option<&str> {
        if let Some(o) = self.object(id) {
            return Some(&o.category);
        }
        self.structure
            .iter()
            .find(|s| s.instance == id)
            .map(|s| s.kind.category())
    }

    /// Reads a scene from a JSON file and validates it.
    ///
    /// # Errors
    /// [`SceneError`] naming the file and the offending field.
    pub fn read(path: &Path) -> Result<SceneSpec, SceneError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Io {
            path: p.clone(),
            source,
        })?;
        Self::from_json(&text, &p)
    }

    /// Parses and validates a scene from JSON text; `origin` names it in errors.
    ///
    /// # Errors
    /// [`SceneError::Parse`] or [`SceneError::Invalid`].
    pub fn from_json(text: &str, origin: &str) -> Result<SceneSpec, SceneError> {
        let de = &mut serde_json::Deserializer::from_str(text);
        let spec: SceneSpec =
            serde_path_to_error_json(de).map_err(|(field, message)| SceneError::Parse {
                path: origin.to_owned(),
                field,
                message,
            })?;
        spec.validate(origin)?;
        Ok(spec)
    }

    /// Writes the scene as pretty JSON.
    ///
    /// # Errors
    /// [`SceneError::Io`].
    pub fn write(&self, path: &Path) -> Result<(), SceneError> {
        let p = path.display().to_string();
        let text = serde_json::to_string_pretty(self).map_err(|e| SceneError::Invalid {
            path: p.clone(),
            field: "<root>".into(),
            message: e.to_string(),
        })?;
        std::fs::write(path, text).map_err(|source| SceneError::Io { path: p, source })
    }

    /// Checks the rules a scene must keep: the format version, a finite floor height, walls and
    /// bounds of positive size at most [`MAX_SCENE_EXTENT_M`], unique non-zero instance ids,
    /// known categories, finite non-degenerate boxes, rooms and objects inside the house (the
    /// bounds, between floor and ceiling), finite doors of positive width, rooms and supports
    /// that exist.
    ///
    /// # Errors
    /// [`SceneError::Invalid`] naming `origin` and the first offending field.
    pub fn validate(&self, origin: &str) -> Result<(), SceneError> {
        let bad = |field: String, message: String| SceneError::Invalid {
            path: origin.to_owned(),
            field,
            message,
        };
        if self.format_version != SCENE_FORMAT_VERSION {
            return Err(bad(
                "format_version".into(),
                format!(
                    "is {}, this build reads version {SCENE_FORMAT_VERSION}",
                    self.format_version
                ),
            ));
        }
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        if !self.floor_y.is_finite() {
            return Err(bad(
                "floor_y".into(),
                format!("is {}, must be finite", self.floor_y),
            ));
        }
        if !(self.wall_height_m > 0.0 && self.wall_height_m <= MAX_SCENE_EXTENT_M) {
            return Err(bad(
                "wall_height_m".into(),
                format!(
                    "is {}, must be in (0, {MAX_SCENE_EXTENT_M}] metres",
                    self.wall_height_m
                ),
            ));
        }
        let b = self.bounds;
        let extent_ok = |v: f32| v > 0.0 && v <= MAX_SCENE_EXTENT_M;
        if !(finite(&[b.min[0], b.min[1], b.max[0], b.max[1]])
            && extent_ok(b.width())
            && extent_ok(b.depth()))
        {
            return Err(bad(
                "bounds".into(),
                format!(
                    "{:?}..{:?} must be a finite rectangle with positive size of at most \
                     {MAX_SCENE_EXTENT_M} m along x and z",
                    b.min, b.max
                ),
            ));
        }
        let tol = CONTAINMENT_TOLERANCE_M;
        let in_bounds = |min: [f32; 2], max: [f32; 2]| {
            (0..2).all(|k| min[k] >= b.min[k] - tol && max[k] <= b.max[k] + tol)
        };
        if self.rooms.is_empty() {
            return Err(bad(
                "rooms".into(),
                "a scene needs at least one room".into(),
            ));
        }
        for (i, r) in self.rooms.iter().enumerate() {
            if r.id.0 as usize != i {
                return Err(bad(
                    format!("rooms[{i}].id"),
                    format!("is {}, expected {i}", r.id),
                ));
            }
            if !finite(&[r.rect.min[0], r.rect.min[1], r.rect.max[0], r.rect.max[1]])
                || r.rect.width() <= 0.0
                || r.rect.depth() <= 0.0
            {
                return Err(bad(
                    format!("rooms[{i}].rect"),
                    "must be a finite rectangle with positive size".into(),
                ));
            }
            if !in_bounds(r.rect.min, r.rect.max) {
                return Err(bad(
                    format!("rooms[{i}].rect"),
                    format!(
                        "{:?}..{:?} lies outside the house bounds {:?}..{:?}",
                        r.rect.min, r.rect.max, b.min, b.max
                    ),
                ));
            }
        }
        let mut seen = std::collections::HashSet::new();
        for (i, s) in self.structure.iter().enumerate() {
            if s.instance.is_none() || !seen.insert(s.instance) {
                return Err(bad(
                    format!("structure[{i}].instance"),
                    format!("{} is zero or repeated", s.instance),
                ));
            }
            if !finite(&s.min) || !finite(&s.max) || (0..3).any(|k| s.max[k] <= s.min[k]) {
                return Err(bad(
                    format!("structure[{i}]"),
                    "min/max must be finite with max > min".into(),
                ));
            }
        }
        let priors = priors::Priors::embedded();
        for (i, o) in self.objects.iter().enumerate() {
            if o.instance.is_none() || !seen.insert(o.instance) {
                return Err(bad(
                    format!("objects[{i}].instance"),
                    format!("{} is zero or repeated", o.instance),
                ));
            }
            if priors.category(&o.category).is_none() {
                return Err(bad(
                    format!("objects[{i}].category"),
                    format!("unknown category `{}`", o.category),
                ));
            }
            if !finite(&o.center)
                || !finite(&o.size)
                || o.size.iter().any(|&s| s <= 0.0)
                || !o.yaw_rad.is_finite()
            {
                return Err(bad(
                    format!("objects[{i}]"),
                    "center/size/yaw must be finite with positive size".into(),
                ));
            }
            let (lo, hi) = o.aabb();
            if !in_bounds([lo[0], lo[2]], [hi[0], hi[2]])
                || lo[1] < self.floor_y - tol
                || hi[1] > self.floor_y + self.wall_height_m + tol
            {
                return Err(bad(
                    format!("objects[{i}]"),
                    format!(
                        "its box {lo:?}..{hi:?} lies outside the house (bounds {:?}..{:?}, \
                         floor at {} m, walls {} m high)",
                        b.min, b.max, self.floor_y, self.wall_height_m
                    ),
                ));
            }
            if self.room(o.room).is_none() {
                return Err(bad(
                    format!("objects[{i}].room"),
                    format!("room {} does not exist", o.room),
                ));
            }
        }
        for (i, o) in self.objects.iter().enumerate() {
            if let Some(s) = o.support
                && self.object(s).is_none()
            {
                return Err(bad(
                    format!("objects[{i}].support"),
                    format!("instance {s} does not exist"),
                ));
            }
        }
        for (i, d) in self.doors.iter().enumerate() {
            if !finite(&d.center) {
                return Err(bad(
                    format!("doors[{i}].center"),
                    format!("{:?} must be finite", d.center),
                ));
            }
            if !(d.width_m.is_finite() && d.width_m > 0.0) {
                return Err(bad(
                    format!("doors[{i}].width_m"),
                    format!("is {}, must be a positive number of metres", d.width_m),
                ));
            }
            for r in d.rooms {
                if self.room(r).is_none() {
                    return Err(bad(
                        format!("doors[{i}].rooms"),
                        format!("room {r} does not exist"),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Deserialises with the JSON path of the failing field; returns `(path, message)` on error.
fn serde_path_to_error_json<'de, T: Deserialize<'de>>(
    de: &mut serde_json::Deserializer<serde_json::de::StrRead<'de>>,
) -> Result<T, (String, String)> {
    let mut track = serde_path_to_error::Track::new();
    let tracked = serde_path_to_error::Deserializer::new(&mut *de, &mut track);
    match T::deserialize(tracked) {
        Ok(v) => match de.end() {
            Ok(()) => Ok(v),
            Err(e) => Err(("<root>".into(), e.to_string())),
        },
        Err(e) => Err((track.path().to_string(), e.to_string())),
    }
}
