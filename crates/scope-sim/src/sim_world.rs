//! [`SimWorld`]: the embedded implementation of [`scope_core::world::World`].
//!
//! It holds one house ([`SceneSpec`]), the ray-cast [`Renderer`] of that house and its
//! [`NavGrid`], all built once in [`SimWorld::new`] and read-only afterwards, so one `SimWorld`
//! is shared by every thread and actor of an episode (`Send + Sync`, no interior mutability).
//! Everything the trait asks is answered here by delegation: rendering by the renderer (after the
//! camera is checked to be inside the house), navigability, snapping, geodesics, paths and hops
//! by the grid (whose `Option`s become [`WorldError::OffMap`] / [`WorldError::Unreachable`]),
//! objects from the scene. [`SimWorld::render_view`] is the convenience for the CLI and tests:
//! it renders an agent's camera view into a freshly allocated [`Frame`].

use crate::nav::{NavError, NavGrid};
use crate::render::{RenderError, Renderer};
use crate::scene::{ObjectSpec, SceneError, SceneSpec};
use scope_core::camera::PinholeIntrinsics;
use scope_core::config::{AgentConfig, ScopeConfig};
use scope_core::frame::{AgentState, Point3, Pose};
use scope_core::ids::{InstanceId, SceneId};
use scope_core::world::{FrameBuffers, MoveOutcome, ObjectInfo, World, WorldError};

/// How far (metres) a camera may sit outside the house's footprint, below its floor or above its
/// walls and still be rendered (a camera exactly on a wall's outer face is fine).
const POSE_TOLERANCE_M: f32 = 0.05;

/// Errors building a [`SimWorld`].
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The scene breaks a scene rule (see [`SceneSpec::validate`]).
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// The navigable grid could not be built (cell size, footprint too large).
    #[error("scene {scene}: navigable grid: {source}")]
    Nav {
        /// The scene.
        scene: SceneId,
        /// What failed.
        source: NavError,
    },
}

/// One rendered frame with owned buffers (row-major, top row first). `Debug` prints sizes, not
/// pixels.
#[derive(Clone, PartialEq)]
pub struct Frame {
    /// RGB, 3 bytes per pixel.
    pub rgb: Vec<u8>,
    /// Planar depth (metres along the camera's −z); the configured miss depth where nothing is
    /// seen.
    pub depth_m: Vec<f32>,
    /// Instance id per pixel; 0 where nothing is seen.
    pub instance: Vec<u32>,
    /// The camera it was rendered with.
    pub intrinsics: PinholeIntrinsics,
}

impl std::fmt::Debug for Frame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Frame")
            .field("width", &self.intrinsics.width)
            .field("height", &self.intrinsics.height)
            .field("rgb_bytes", &self.rgb.len())
            .field("depth_px", &self.depth_m.len())
            .field("instance_px", &self.instance.len())
            .finish()
    }
}

impl Frame {
    /// A black frame (depth 0, instance 0) of the size of `intrinsics`.
    pub fn zeroed(intrinsics: PinholeIntrinsics) -> Frame {
        let n = intrinsics.pixel_count();
        Frame {
            rgb: vec![0; 3 * n],
            depth_m: vec![0.0; n],
            instance: vec![0; n],
            intrinsics,
        }
    }

    /// Mutable views of the three channels, for [`World::render`].
    pub fn buffers(&mut self) -> FrameBuffers<'_> {
        FrameBuffers {
            rgb: &mut self.rgb,
            depth_m: &mut self.depth_m,
            instance: &mut self.instance,
        }
    }
}

/// The embedded world: one house, its renderer and its navigable grid (see the module docs).
#[derive(Debug)]
pub struct SimWorld {
    scene: SceneSpec,
    renderer: Renderer,
    nav: NavGrid,
    agent: AgentConfig,
}

impl SimWorld {
    /// Builds the world of `scene` with the agent, navigation and render settings of `cfg`: the
    /// scene is validated, its ray-cast world and navigable grid are built.
    ///
    /// # Errors
    /// [`SimError::Scene`] for a scene that breaks a scene rule, [`SimError::Nav`] when the grid
    /// cannot be built.
    pub fn new(scene: SceneSpec, cfg: &ScopeConfig) -> Result<SimWorld, SimError> {
        scene.validate(&format!("scene {}", scene.scene_id))?;
        let renderer = Renderer::new(&scene, &cfg.render);
        Self::with_renderer(scene, renderer, cfg)
    }

    /// Builds the world of `scene` around an existing renderer (e.g. one over imported meshes);
    /// the scene is not re-validated.
    ///
    /// # Errors
    /// [`SimError::Nav`] when the grid cannot be built.
    pub fn with_renderer(
        scene: SceneSpec,
        renderer: Renderer,
        cfg: &ScopeConfig,
    ) -> Result<SimWorld, SimError> {
        let nav = NavGrid::try_build(&scene, &cfg.agent, &cfg.navigation).map_err(|source| {
            SimError::Nav {
                scene: scene.scene_id.clone(),
                source,
            }
        })?;
        tracing::debug!(
            scene = %scene.scene_id,
            objects = scene.objects.len(),
            navigable_m2 = nav.navigable_area_m2(),
            "sim world ready"
        );
        Ok(SimWorld {
            scene,
            renderer,
            nav,
            agent: cfg.agent.clone(),
        })
    }

    /// The house.
    pub fn scene(&self) -> &SceneSpec {
        &self.scene
    }

    /// The navigable grid.
    pub fn nav(&self) -> &NavGrid {
        &self.nav
    }

    /// The renderer.
    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }

    /// The agent settings (camera height and tilt used by [`SimWorld::render_view`]).
    pub fn agent_config(&self) -> &AgentConfig {
        &self.agent
    }

    /// Renders what the agent's camera sees — mounted `agent.camera_height_m` above `agent`'s
    /// base, tilted `agent.camera_tilt_deg`, turned `yaw_offset_rad` (radians, positive left)
    /// from its heading — into a newly allocated frame of `k`'s size.
    ///
    /// # Errors
    /// As [`World::render`].
    pub fn render_view(
        &self,
        agent: &AgentState,
        yaw_offset_rad: f32,
        k: &PinholeIntrinsics,
    ) -> Result<Frame, WorldError> {
        let pose = agent.camera_pose(
            self.agent.camera_height_m,
            yaw_offset_rad,
            self.agent.camera_tilt_deg.to_radians(),
        );
        let mut frame = Frame::zeroed(*k);
        self.render(&pose, k, frame.buffers())?;
        Ok(frame)
    }

    /// Whether a camera at `p` is inside the house: within its footprint and between its floor
    /// and the top of its walls (with a 5 cm tolerance).
    pub fn inside_house(&self, p: &Point3) -> bool {
        let b = &self.scene.bounds;
        let t = POSE_TOLERANCE_M;
        p.x >= b.min[0] - t
            && p.x <= b.max[0] + t
            && p.z >= b.min[1] - t
            && p.z <= b.max[1] + t
            && p.y >= self.scene.floor_y - t
            && p.y <= self.scene.floor_y + self.scene.wall_height_m + t
    }

    /// Snaps `p`, or names it as off the map.
    fn snapped(&self, p: &Point3) -> Result<Point3, WorldError> {
        self.nav.snap_point(p).ok_or_else(|| WorldError::off_map(p))
    }
}

fn object_info(o: &ObjectSpec) -> ObjectInfo {
    ObjectInfo {
        instance: o.instance,
        category: o.category.clone(),
        center: Point3::from(o.center),
        extent_m: o.world_extent(),
    }
}

impl World for SimWorld {
    fn scene_id(&self) -> &SceneId {
        &self.scene.scene_id
    }

    fn navigable_area_m2(&self) -> f32 {
        self.nav.navigable_area_m2()
    }

    fn render(
        &self,
        world_from_camera: &Pose,
        intrinsics: &PinholeIntrinsics,
        out: FrameBuffers<'_>,
    ) -> Result<(), WorldError> {
        let t = world_from_camera.translation.vector;
        let at = Point3::new(t.x, t.y, t.z);
        let outside = || WorldError::PoseOutside {
            x: t.x,
            y: t.y,
            z: t.z,
        };
        if !self.inside_house(&at) {
            return Err(outside());
        }
        let got = out.rgb.len();
        self.renderer
            .render(world_from_camera, intrinsics, out)
            .map_err(|e| match e {
                RenderError::Buffer(w) => w,
                RenderError::BadPose(_) => outside(),
                // The trait has no zero-size variant: report the image that needs no pixels.
                RenderError::ZeroSize { width, height } => WorldError::BufferSize {
                    channel: "rgb",
                    width,
                    height,
                    expected: 0,
                    got,
                },
                RenderError::Image { .. } => WorldError::BufferSize {
                    channel: "rgb",
                    width: intrinsics.width,
                    height: intrinsics.height,
                    expected: 3 * intrinsics.pixel_count(),
                    got,
                },
            })
    }

    fn is_navigable(&self, p: &Point3) -> bool {
        self.nav.is_navigable(p)
    }

    fn snap_point(&self, p: &Point3) -> Result<Point3, WorldError> {
        self.snapped(p)
    }

    fn geodesic_distance(&self, from: &Point3, targets: &[Point3]) -> Result<f32, WorldError> {
        let start = self.snapped(from)?;
        self.nav
            .geodesic_distance(&start, targets)
            .ok_or(WorldError::Unreachable)
    }

    fn shortest_path(&self, from: &Point3, to: &Point3) -> Result<Vec<Point3>, WorldError> {
        let start = self.snapped(from)?;
        let goal = self.snapped(to)?;
        self.nav
            .shortest_path(&start, &goal)
            .ok_or(WorldError::Unreachable)
    }

    fn move_towards(
        &self,
        from: &Point3,
        to: &Point3,
        max_hop_m: f32,
    ) -> Result<MoveOutcome, WorldError> {
        let start = self.snapped(from)?;
        let goal = self.snapped(to)?;
        self.nav
            .move_towards(&start, &goal, max_hop_m)
            .ok_or(WorldError::Unreachable)
    }

    fn object(&self, id: InstanceId) -> Result<ObjectInfo, WorldError> {
        self.scene
            .object(id)
            .map(object_info)
            .ok_or(WorldError::UnknownInstance(id))
    }

    fn objects(&self) -> Vec<ObjectInfo> {
        self.scene.objects.iter().map(object_info).collect()
    }

    fn category_of(&self, id: InstanceId) -> Option<&str> {
        self.scene.category_of(id)
    }

    fn room_type_at(&self, x: f32, z: f32) -> Option<String> {
        self.scene
            .room_at(x, z)
            .map(|r| r.room_type.key().to_owned())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::tests::two_rooms;

    fn house() -> SimWorld {
        let cfg = ScopeConfig::default();
        let scene = crate::scene::generate::generate(3, &cfg.scene, &cfg.agent).unwrap();
        SimWorld::new(scene, &cfg).unwrap()
    }

    fn k(w: u32, h: u32) -> PinholeIntrinsics {
        PinholeIntrinsics::from_hfov(w, h, 120.0).unwrap()
    }

    /// A navigable point near the middle of the first room.
    fn start(w: &SimWorld) -> Point3 {
        let c = w.scene().rooms[0].rect.center();
        w.snap_point(&Point3::new(c[0], 0.0, c[1])).unwrap()
    }

    #[test]
    fn renders_an_agent_view_of_the_house() {
        let w = house();
        let agent = AgentState {
            position: start(&w),
            yaw_rad: 0.3,
        };
        let f = w.render_view(&agent, 0.0, &k(48, 32)).unwrap();
        assert_eq!(f.rgb.len(), 48 * 32 * 3);
        assert_eq!(f.depth_m.len(), 48 * 32);
        // Inside a closed house every pixel sees a surface, at a sensible depth.
        assert!(f.instance.iter().all(|&i| i != 0));
        assert!(f.depth_m.iter().all(|&d| d > 0.0 && d < 30.0));
        assert!(f.rgb.iter().any(|&c| c > 0));
        // Every instance seen is known to the scene.
        assert!(
            f.instance
                .iter()
                .all(|&i| w.scene().category_of(InstanceId(i)).is_some())
        );
        assert!(format!("{f:?}").contains("rgb_bytes"));
    }

    #[test]
    fn render_rejects_a_camera_outside_and_bad_buffers() {
        let w = house();
        let b = w.scene().bounds;
        let outside = scope_core::frame::camera_pose(
            &Point3::new(b.max[0] + 5.0, 0.0, b.min[1]),
            0.0,
            1.5,
            0.0,
        );
        let mut f = Frame::zeroed(k(8, 8));
        assert!(matches!(
            w.render(&outside, &k(8, 8), f.buffers()),
            Err(WorldError::PoseOutside { .. })
        ));
        let agent = AgentState {
            position: start(&w),
            yaw_rad: 0.0,
        };
        let inside = agent.camera_pose(1.5, 0.0, -0.5);
        let mut small = Frame::zeroed(k(4, 4));
        assert!(matches!(
            w.render(&inside, &k(8, 8), small.buffers()),
            Err(WorldError::BufferSize { channel: "rgb", .. })
        ));
        let mut zero = Frame::zeroed(k(1, 1));
        let zero_k = PinholeIntrinsics {
            width: 0,
            ..k(1, 1)
        };
        assert!(w.render(&inside, &zero_k, zero.buffers()).is_err());
    }

    #[test]
    fn navigation_queries_map_to_world_errors() {
        let cfg = ScopeConfig::default();
        let w = SimWorld::new(two_rooms(0.34), &cfg).unwrap();
        let (a, b) = (Point3::new(3.0, 0.0, 2.0), Point3::new(5.0, 0.0, 2.0));
        assert_eq!(w.geodesic_distance(&a, &[b]), Err(WorldError::Unreachable));
        assert_eq!(w.shortest_path(&a, &b), Err(WorldError::Unreachable));
        assert_eq!(w.move_towards(&a, &b, 1.0), Err(WorldError::Unreachable));
        let far = Point3::new(50.0, 0.0, 50.0);
        assert!(matches!(
            w.geodesic_distance(&far, &[b]),
            Err(WorldError::OffMap { .. })
        ));
        assert!(matches!(
            w.shortest_path(&a, &far),
            Err(WorldError::OffMap { .. })
        ));
        assert!(matches!(w.snap_point(&far), Err(WorldError::OffMap { .. })));
        assert_eq!(
            w.geodesic_distance(&a, &[far]),
            Err(WorldError::Unreachable)
        );

        let w = SimWorld::new(two_rooms(0.9), &cfg).unwrap();
        let d = w.geodesic_distance(&a, &[b]).unwrap();
        assert!((d - 2.0).abs() < 0.01);
        let m = w.move_towards(&a, &b, 1.0).unwrap();
        assert!(!m.arrived && (m.travelled_m - 1.0).abs() < 1e-4);
        assert!(w.is_navigable(&m.position));
        assert!(w.navigable_area_m2() > 20.0);
    }

    #[test]
    fn objects_come_from_the_scene() {
        let w = house();
        let all = w.objects();
        assert_eq!(all.len(), w.scene().objects.len());
        let first = &w.scene().objects[0];
        let info = w.object(first.instance).unwrap();
        assert_eq!(info.category, first.category);
        assert_eq!(info.extent_m, first.world_extent());
        let wall = w.scene().structure[0].instance;
        assert_eq!(w.object(wall), Err(WorldError::UnknownInstance(wall)));
        assert_eq!(w.scene_id(), &w.scene().scene_id);
    }

    #[test]
    fn bad_scenes_are_errors() {
        let cfg = ScopeConfig::default();
        let mut s = two_rooms(0.9);
        s.format_version = 99;
        assert!(matches!(SimWorld::new(s, &cfg), Err(SimError::Scene(_))));
        let mut cfg = ScopeConfig::default();
        cfg.navigation.cell_m = 0.0;
        assert!(matches!(
            SimWorld::new(two_rooms(0.9), &cfg),
            Err(SimError::Nav { .. })
        ));
    }
}
