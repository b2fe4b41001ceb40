//! The simulated world's sections: the agent's body and camera (`[agent]`), the navigable
//! grid (`[navigation]`), the procedural house generator (`[scene]`), the renderer's shading
//! (`[render]`) and the episode generators and dataset loaders (`[episodes]`). Their ranges
//! are checked by [`ScopeConfig::validate`](super::ScopeConfig::validate).

use serde::{Deserialize, Serialize};

/// The agent's body and camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    /// Radius of the agent's cylinder (metres); obstacles are inflated by it for navigation.
    pub radius_m: f32,
    /// Height of the camera above the floor (metres).
    pub camera_height_m: f32,
    /// Camera pitch (degrees; negative looks down).
    pub camera_tilt_deg: f32,
    /// Horizontal field of view of the observation camera (degrees).
    pub hfov_deg: f32,
    /// Observation image width (pixels). The paper renders 1280².
    pub image_width: u32,
    /// Observation image height (pixels).
    pub image_height: u32,
    /// Longest hop of one navigation step along the planned path (metres).
    pub max_hop_m: f32,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            radius_m: 0.18,
            camera_height_m: 1.5,
            camera_tilt_deg: -30.0,
            hfov_deg: 120.0,
            image_width: 1280,
            image_height: 1280,
            max_hop_m: 1.0,
        }
    }
}

/// The navigable grid of the embedded simulator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NavigationConfig {
    /// Side of one grid cell (metres).
    pub cell_m: f32,
    /// Obstacles are solids whose vertical extent overlaps [floor + `obstacle_min_height_m`,
    /// floor + `obstacle_max_height_m`] (metres): lower things (rugs) are walked over, higher
    /// things (wall cabinets, lamps hanging) are walked under.
    pub obstacle_min_height_m: f32,
    /// Upper end of the obstacle band above the floor (metres).
    pub obstacle_max_height_m: f32,
    /// Farthest a point may be from the navigable area and still snap onto it (metres).
    pub snap_radius_m: f32,
    /// Navigable islands smaller than this (m², area of cell centres) are dropped: pockets
    /// between furniture where the agent's centre fits but which it cannot leave. The largest
    /// island is always kept. 0 keeps every island.
    pub min_island_m2: f32,
}

impl Default for NavigationConfig {
    fn default() -> Self {
        Self {
            cell_m: 0.05,
            obstacle_min_height_m: 0.05,
            obstacle_max_height_m: 1.6,
            snap_radius_m: 2.0,
            min_island_m2: 0.1,
        }
    }
}

/// The procedural house generator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneConfig {
    /// Smallest floor area of a generated house (m²).
    pub min_area_m2: f32,
    /// Largest floor area of a generated house (m²).
    pub max_area_m2: f32,
    /// Fewest rooms of a generated house.
    pub min_rooms: u32,
    /// Most rooms of a generated house.
    pub max_rooms: u32,
    /// Smallest side of a room (metres).
    pub min_room_side_m: f32,
    /// Wall height (metres).
    pub wall_height_m: f32,
    /// Wall thickness (metres).
    pub wall_thickness_m: f32,
    /// Width of a door gap (metres).
    pub door_width_m: f32,
    /// A category is placed in a room with its prior P(present | room) times this factor
    /// (clamped to 1); larger values furnish rooms more densely.
    pub presence_scale: f32,
    /// Most instances of one category in one room.
    pub max_instances_per_room: u32,
    /// Most small objects placed on one receptacle.
    pub max_items_per_receptacle: u32,
    /// Height of the top of a door gap above the floor (metres); the door-frame lintel fills the
    /// wall from here to the ceiling.
    pub door_height_m: f32,
    /// Depth of the keep-clear zone in front of each door, on both sides (metres); no furniture
    /// stands in it.
    pub door_clearance_m: f32,
    /// A house with at least this many rooms gets a hallway that the other rooms open onto.
    pub hallway_min_rooms: u32,
    /// Narrowest hallway (metres); a generated hallway is up to 0.4 m wider.
    pub hallway_width_m: f32,
    /// Smallest typical room area (m²): a house of n rooms gets an area in
    /// [n × `room_area_min_m2`, n × `room_area_max_m2`] (clamped to the area range).
    pub room_area_min_m2: f32,
    /// Largest typical room area (m²), see `room_area_min_m2`.
    pub room_area_max_m2: f32,
    /// Largest ratio of the long to the short side of the house footprint.
    pub max_aspect_ratio: f32,
    /// Free floor kept between a `floor_middle` piece and the walls, on top of the agent's
    /// diameter (metres).
    pub middle_wall_gap_m: f32,
    /// Relative random scale of the priors' sizes: each object is scaled by a factor in
    /// [1 − `size_jitter`, 1 + `size_jitter`] (dimensionless).
    pub size_jitter: f32,
    /// Probability of each extra door (beyond the spanning tree that connects every room) that
    /// makes a loop; bathrooms never get extra doors.
    pub extra_door_prob: f32,
    /// Most chairs around one table (desks get one chair).
    pub max_seats_per_table: u32,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            min_area_m2: 60.0,
            max_area_m2: 200.0,
            min_rooms: 4,
            max_rooms: 10,
            min_room_side_m: 2.4,
            wall_height_m: 2.6,
            wall_thickness_m: 0.1,
            door_width_m: 0.9,
            presence_scale: 1.3,
            max_instances_per_room: 3,
            max_items_per_receptacle: 3,
            door_height_m: 2.1,
            door_clearance_m: 1.0,
            hallway_min_rooms: 6,
            hallway_width_m: 1.6,
            room_area_min_m2: 14.0,
            room_area_max_m2: 22.0,
            max_aspect_ratio: 1.8,
            middle_wall_gap_m: 0.6,
            size_jitter: 0.15,
            extra_door_prob: 0.3,
            max_seats_per_table: 6,
        }
    }
}

/// How the embedded simulator makes its views (`render.renderer`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RendererKind {
    /// One ray per pixel into the scene's exact shapes: the reference the rasterizer is
    /// checked against.
    Raycast,
    /// The scene's triangles projected and scan converted (cylinders as prisms of
    /// `render.raster_cylinder_segments` sides), shaded as the ray caster shades: the default,
    /// about twice as fast per view (BENCHMARKS.md).
    #[default]
    Raster,
}

/// The renderer's shading model: Lambert with one directional light and an ambient term.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderConfig {
    /// Ray caster or rasterizer.
    pub renderer: RendererKind,
    /// Sides of the polygon the rasterizer gives an upright cylinder (at least 3; a multiple
    /// of 4 keeps the cylinder's exact bounds).
    pub raster_cylinder_segments: u32,
    /// Direction *towards* the light in the habitat frame (normalised when used).
    pub light_dir: [f32; 3],
    /// Ambient light fraction in [0, 1].
    pub ambient: f32,
    /// Strength of the procedural texture modulation in [0, 1] (0 = flat albedo).
    pub texture_strength: f32,
    /// Depth written for pixels that see no surface (metres; 0 is the habitat convention).
    pub miss_depth_m: f32,
    /// Farthest planar depth a camera ray is traced to (metres); surfaces beyond are misses.
    pub max_range_m: f32,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            renderer: RendererKind::Raster,
            raster_cylinder_segments: 32,
            light_dir: [0.35, 0.85, 0.4],
            ambient: 0.35,
            texture_strength: 0.25,
            miss_depth_m: 0.0,
            max_range_m: 100.0,
        }
    }
}

/// The episode generators and dataset loaders.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EpisodesConfig {
    /// GOAT episodes generated per house.
    pub goat_episodes_per_house: u32,
    /// Fewest subtasks of a GOAT episode.
    pub goat_min_subtasks: u32,
    /// Most subtasks of a GOAT episode.
    pub goat_max_subtasks: u32,
    /// Descriptions longer than this many words are dropped by the loader and never generated.
    pub description_max_words: u32,
    /// View points lie within this distance of the goal object's surface footprint (metres).
    pub view_point_radius_m: f32,
    /// Most view points written per goal instance.
    pub max_view_points: u32,
    /// A view point must see at least this fraction of the image covered by the goal object.
    pub min_view_coverage: f32,
    /// Image goals written per goal instance.
    pub image_goals_per_instance: u32,
    /// Image-goal image size (pixels, square), as in GOAT-Bench.
    pub image_goal_size: u32,
    /// A-EQA questions generated per house (the question kinds are cycled: object, attribute,
    /// state, spatial, counting, localisation, functional, world knowledge).
    pub aeqa_questions_per_house: u32,
    /// Two objects whose footprints are at most this far apart on the floor count as "next to"
    /// each other in descriptions and questions (metres).
    pub near_relation_m: f32,
    /// An object is called "large" (or "small") in a description when its linear size is at
    /// least this factor above (or below) its category's typical size (dimensionless, > 1).
    pub size_word_ratio: f32,
    /// Resolution of the low-resolution renders used to find view points and to measure image
    /// goals (pixels, square).
    pub visibility_render_size: u32,
    /// Candidate view points tried per goal instance (navigable cells sampled within
    /// `view_point_radius_m`; each one is rendered).
    pub view_point_candidates: u32,
    /// An image-goal picture is kept only when at least this fraction of the object is neither
    /// cropped nor hidden (GOAT-Bench's own pictures all show ≥ 0.7), in [0, 1].
    pub image_goal_min_object_coverage: f32,
}

impl Default for EpisodesConfig {
    fn default() -> Self {
        Self {
            goat_episodes_per_house: 4,
            goat_min_subtasks: 5,
            goat_max_subtasks: 10,
            description_max_words: 55,
            view_point_radius_m: 1.0,
            max_view_points: 12,
            min_view_coverage: 0.002,
            image_goals_per_instance: 3,
            image_goal_size: 512,
            aeqa_questions_per_house: 8,
            near_relation_m: 1.0,
            size_word_ratio: 1.08,
            visibility_render_size: 96,
            view_point_candidates: 24,
            image_goal_min_object_coverage: 0.7,
        }
    }
}

/// Which world backs an episode besides the embedded simulator (`[world]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct WorldConfig {
    /// The habitat-sim bridge (`crates/scope-habitat`, `docs/bridge.md`).
    pub habitat: HabitatConfig,
}

/// The habitat-sim bridge processes (`[world.habitat]`): one `python -m scope_habitat serve`
/// per scene in flight, spoken to over iceoryx2 by `scope-habitat`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HabitatConfig {
    /// The Python interpreter that has `scope_habitat` and habitat-sim 0.2.5 installed (a path or
    /// a name looked up on `PATH`).
    pub python: String,
    /// Longest wait for one reply of the bridge (seconds); a hung bridge fails the call then.
    pub request_timeout_s: f32,
    /// Longest wait for a started bridge to create its services (seconds).
    pub start_timeout_s: f32,
    /// Bridge processes kept at once (one per scene in flight).
    pub pool_size: u32,
    /// After SIGTERM a bridge has this long to exit before it is SIGKILLed (seconds).
    pub stop_grace_s: f32,
    /// Radius of habitat-sim's agent (metres): 3D-Mem keeps `AgentConfiguration`'s default
    /// 0.1 (the embedded map plans with `agent.radius_m`; habitat navigates on the scene's own
    /// navmesh).
    pub agent_radius_m: f32,
    /// Height of habitat-sim's agent (metres): `AgentConfiguration`'s default 1.5, as 3D-Mem.
    pub agent_height_m: f32,
}

impl Default for HabitatConfig {
    fn default() -> Self {
        Self {
            python: "python3".to_owned(),
            request_timeout_s: 120.0,
            start_timeout_s: 60.0,
            pool_size: 1,
            stop_grace_s: 5.0,
            agent_radius_m: 0.1,
            agent_height_m: 1.5,
        }
    }
}
