//! [`HabitatWorld`]: the [`World`] trait over a habitat-sim bridge.
//!
//! One world is one loaded scene of one bridge. The scene is loaded with the settings of the
//! configuration (`agent.image_width/height`, `agent.hfov_deg`, `agent.camera_height_m`,
//! `agent.camera_tilt_deg`, and, as 3D-Mem configures its agent, radius
//! `world.habitat.agent_radius_m` (0.1) and height `world.habitat.agent_height_m` (1.5)); the
//! navmesh is the scene's own, not recomputed. Every
//! query is one request: the geodesic distance to many targets is one `geodesic_distance`
//! request with all end points (the minimum of per-point paths, as the SCOPE reference's
//! success check), `move_towards` is one `find_path` walked along its points up to the hop.
//! The semantic objects are read once at load.
//!
//! Failures map to [`WorldError`]: no path → [`WorldError::Unreachable`], nothing navigable
//! near → [`WorldError::OffMap`], an unknown id → [`WorldError::UnknownInstance`], anything
//! else (timeouts, a dead bridge, server errors) → [`WorldError::Bridge`] with the message.

use crate::client::{BridgeClient, BridgeError, BridgeFrame};
use crate::process::BridgeProcess;
use crate::protocol::Kind;
use scope_core::camera::PinholeIntrinsics;
use scope_core::config::ScopeConfig;
use scope_core::frame::{Point3, Pose};
use scope_core::ids::{InstanceId, SceneId};
use scope_core::world::{
    FrameBuffers, FrameView, HeldFrame, MoveOutcome, ObjectInfo, OwnedFrame, World, WorldError,
};
use serde::Deserialize;
use serde_json::json;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

/// Categories of structure, not objects: left out of [`World::objects`].
const STRUCTURE: [&str; 3] = ["wall", "floor", "ceiling"];

/// Largest height difference (metres) between a point and the navmesh below it for
/// [`World::is_navigable`] (habitat's `max_y_delta` default).
const MAX_Y_DELTA_M: f32 = 0.5;

/// Whether the scene's semantic annotations are used (`load_scene`'s `semantic`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SemanticMode {
    /// Required (GOAT-Bench): `ID.semantic.glb` and `ID.semantic.txt` must exist.
    On,
    /// Not used.
    Off,
    /// Used when both files exist (A-EQA).
    #[default]
    Auto,
}

impl SemanticMode {
    fn wire(self) -> &'static str {
        match self {
            SemanticMode::On => "on",
            SemanticMode::Off => "off",
            SemanticMode::Auto => "auto",
        }
    }
}

/// The scene to load.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneSpec {
    /// The `.basis.glb` file (as the bridge sees it).
    pub scene: PathBuf,
    /// The navmesh (`None`: `ID.basis.navmesh` beside the scene).
    pub navmesh: Option<PathBuf>,
    /// The scene dataset configuration (`hm3d_annotated_basis.scene_dataset_config.json`).
    pub scene_dataset_config: Option<PathBuf>,
    /// Semantic annotations.
    pub semantic: SemanticMode,
    /// Seed of the path finder's sampler.
    pub seed: u64,
}

impl SceneSpec {
    /// A spec of `scene` with the defaults (navmesh beside it, semantic auto, seed 0).
    pub fn new(scene: impl Into<PathBuf>) -> Self {
        Self {
            scene: scene.into(),
            navmesh: None,
            scene_dataset_config: None,
            semantic: SemanticMode::Auto,
            seed: 0,
        }
    }

    /// The scene id: the file name without `.basis.glb` (or its last extension).
    pub fn scene_id(&self) -> SceneId {
        let name = self
            .scene
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let id = name
            .strip_suffix(".basis.glb")
            .or_else(|| name.rsplit_once('.').map(|(stem, _)| stem))
            .unwrap_or(&name);
        SceneId(id.to_owned())
    }
}

/// What a world talks to: a bridge it owns (stopped with the world) or a client of a bridge
/// someone else runs.
#[derive(Debug)]
pub enum Connection {
    /// A bridge process of ours.
    Owned(Box<BridgeProcess>),
    /// A bridge run elsewhere.
    External(Box<BridgeClient>),
}

impl Connection {
    /// The client.
    pub fn client(&mut self) -> &mut BridgeClient {
        match self {
            Connection::Owned(p) => p.client(),
            Connection::External(c) => c,
        }
    }

    /// `e` as a [`WorldError::Bridge`], with the exit status and stderr tail of an owned bridge
    /// that has exited.
    fn describe(&mut self, e: &BridgeError) -> WorldError {
        let mut message = e.to_string();
        if let Connection::Owned(p) = self
            && let Some(status) = exit_status_soon(p, matches!(e, BridgeError::Disconnected { .. }))
        {
            message.push_str(&format!(
                " (the bridge process exited: {status}; its stderr:\n{})",
                p.stderr_tail()
            ));
        }
        WorldError::Bridge { message }
    }
}

/// The exit status of an owned bridge; when `gone` (the client saw it go), waits up to 1 s for
/// the kernel to finish the exit (a killed process's leader can be a zombie before its other
/// threads are gone, and only then can it be reaped).
fn exit_status_soon(p: &mut BridgeProcess, gone: bool) -> Option<std::process::ExitStatus> {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(1);
    loop {
        let status = p.try_exit_status();
        if status.is_some() || !gone || std::time::Instant::now() >= deadline {
            return status;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

#[derive(Debug, Deserialize)]
struct Intrinsics {
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
}

#[derive(Debug, Deserialize)]
struct Loaded {
    width: u32,
    height: u32,
    intrinsics: Intrinsics,
    navigable_area_m2: f32,
    lower: [f32; 3],
    upper: [f32; 3],
    semantic: bool,
    scene_epoch: u32,
}

#[derive(Debug, Deserialize)]
struct WireObject {
    semantic_id: u32,
    category: Option<String>,
    center: Option<[f32; 3]>,
    sizes: Option<[f32; 3]>,
    obb_center: Option<[f32; 3]>,
    obb_sizes: Option<[f32; 3]>,
}

#[derive(Debug, Deserialize)]
struct Objects {
    objects: Vec<WireObject>,
}

#[derive(Debug, Deserialize)]
struct Rendered {
    seq: u64,
    request_id: u64,
    width: u32,
    height: u32,
}

#[derive(Debug, Deserialize)]
struct Geodesic {
    distance: Option<f32>,
}

#[derive(Debug, Deserialize)]
struct Path {
    points: Vec<[f32; 3]>,
}

#[derive(Debug, Deserialize)]
struct Navigable {
    navigable: bool,
}

#[derive(Debug, Deserialize)]
struct Snapped {
    point: [f32; 3],
}

fn wire(p: &Point3) -> [f64; 3] {
    [f64::from(p.x), f64::from(p.y), f64::from(p.z)]
}

fn point(p: [f32; 3]) -> Point3 {
    Point3::new(p[0], p[1], p[2])
}

/// The [`World`] of one scene loaded in a habitat-sim bridge. `Send + Sync`: requests are
/// serialised through a mutex (the bridge serves one at a time anyway).
#[derive(Debug)]
pub struct HabitatWorld {
    scene_id: SceneId,
    scene_path: PathBuf,
    conn: Mutex<Connection>,
    intrinsics: PinholeIntrinsics,
    navigable_area_m2: f32,
    lower: Point3,
    upper: Point3,
    semantic: bool,
    scene_epoch: u32,
    objects: Vec<ObjectInfo>,
    /// The category of every semantic id, structure included.
    categories: BTreeMap<InstanceId, String>,
    /// Bridge frames lent out by [`World::render_held`] and not yet dropped.
    lent: Arc<AtomicUsize>,
    /// Frames the client may hold at once (`P/frames`' `subscriber_max_borrowed_samples`).
    max_borrowed: usize,
}

impl HabitatWorld {
    /// Loads `spec` in the bridge with the sensor and agent settings of `cfg` and reads the
    /// scene's objects.
    ///
    /// # Errors
    /// [`WorldError::Bridge`] when the bridge fails to load the scene (the message names the
    /// missing files) or does not answer.
    pub fn load(
        mut conn: Connection,
        cfg: &ScopeConfig,
        spec: &SceneSpec,
    ) -> Result<Self, WorldError> {
        let max_borrowed = conn.client().max_borrowed_frames();
        let a = &cfg.agent;
        let mut body = json!({
            "scene": spec.scene.to_string_lossy(),
            "seed": spec.seed,
            "semantic": spec.semantic.wire(),
            "sensor": {
                "width": a.image_width,
                "height": a.image_height,
                "hfov_deg": a.hfov_deg,
                "sensor_height_m": a.camera_height_m,
                "tilt_rad": a.camera_tilt_deg.to_radians(),
            },
            "agent": {
                "radius_m": cfg.world.habitat.agent_radius_m,
                "height_m": cfg.world.habitat.agent_height_m,
            },
        });
        if let Some(n) = &spec.navmesh {
            body["navmesh"] = json!(n.to_string_lossy());
        }
        if let Some(d) = &spec.scene_dataset_config {
            body["scene_dataset_config"] = json!(d.to_string_lossy());
        }
        let loaded: Loaded = match conn.client().request(Kind::LoadScene, &body) {
            Ok(l) => l,
            Err(e) => return Err(conn.describe(&e)),
        };
        let objects: Objects = match conn.client().request(Kind::SemanticObjects, &json!({})) {
            Ok(o) => o,
            Err(e) => return Err(conn.describe(&e)),
        };
        let categories: BTreeMap<InstanceId, String> = objects
            .objects
            .iter()
            .filter_map(|o| Some((InstanceId(o.semantic_id), o.category.clone()?)))
            .collect();
        let objects = objects
            .objects
            .into_iter()
            .filter_map(|o| {
                let category = o.category.unwrap_or_else(|| "unknown".to_owned());
                if STRUCTURE.contains(&category.as_str()) {
                    return None;
                }
                let (center, sizes) = match (o.center, o.sizes, o.obb_center, o.obb_sizes) {
                    (Some(c), Some(s), _, _) | (_, _, Some(c), Some(s)) => (c, s),
                    _ => return None,
                };
                Some(ObjectInfo {
                    instance: InstanceId(o.semantic_id),
                    category,
                    center: point(center),
                    extent_m: sizes,
                })
            })
            .collect::<Vec<_>>();
        let scene_id = spec.scene_id();
        tracing::info!(
            scene = %scene_id,
            epoch = loaded.scene_epoch,
            semantic = loaded.semantic,
            objects = objects.len(),
            area_m2 = loaded.navigable_area_m2,
            "habitat scene loaded"
        );
        Ok(Self {
            scene_id,
            scene_path: spec.scene.clone(),
            conn: Mutex::new(conn),
            intrinsics: PinholeIntrinsics {
                width: loaded.width,
                height: loaded.height,
                fx: loaded.intrinsics.fx,
                fy: loaded.intrinsics.fy,
                cx: loaded.intrinsics.cx,
                cy: loaded.intrinsics.cy,
            },
            navigable_area_m2: loaded.navigable_area_m2,
            lower: point(loaded.lower),
            upper: point(loaded.upper),
            semantic: loaded.semantic,
            scene_epoch: loaded.scene_epoch,
            objects,
            categories,
            lent: Arc::new(AtomicUsize::new(0)),
            max_borrowed,
        })
    }

    /// The intrinsics of the loaded sensor (the size renders must have).
    pub fn intrinsics(&self) -> &PinholeIntrinsics {
        &self.intrinsics
    }

    /// The navmesh's axis-aligned bounds `(lower, upper)` (metres, habitat frame).
    pub fn bounds(&self) -> (Point3, Point3) {
        (self.lower, self.upper)
    }

    /// Whether frames carry instance ids (the scene was loaded with semantics).
    pub fn has_semantics(&self) -> bool {
        self.semantic
    }

    /// The scene file this world was loaded from ([`SceneSpec::scene`]).
    pub fn scene_path(&self) -> &std::path::Path {
        &self.scene_path
    }

    /// Whether the bridge can still serve: an owned bridge process has not exited (an external
    /// bridge is assumed alive; its requests fail when it is not).
    pub fn bridge_alive(&self) -> bool {
        match self.conn.lock() {
            Ok(mut c) => match &mut *c {
                Connection::Owned(p) => p.try_exit_status().is_none(),
                Connection::External(_) => true,
            },
            Err(_) => false,
        }
    }

    /// The process id of the bridge, when this process owns it.
    pub fn bridge_pid(&self) -> Option<u32> {
        match &*self.conn.lock().ok()? {
            Connection::Owned(p) => Some(p.pid()),
            Connection::External(_) => None,
        }
    }

    /// The bridge's scene epoch of this scene.
    pub fn scene_epoch(&self) -> u32 {
        self.scene_epoch
    }

    /// The connection, for requests the trait does not cover.
    ///
    /// # Errors
    /// [`WorldError::Bridge`] when a thread panicked while holding it.
    pub fn connection(&self) -> Result<MutexGuard<'_, Connection>, WorldError> {
        self.conn.lock().map_err(|_| WorldError::Bridge {
            message: "the bridge connection was poisoned by a panic".to_owned(),
        })
    }

    /// Gives the connection back (e.g. to load the next scene on the same bridge).
    ///
    /// # Errors
    /// [`WorldError::Bridge`] when a thread panicked while holding it.
    pub fn into_connection(self) -> Result<Connection, WorldError> {
        self.conn.into_inner().map_err(|_| WorldError::Bridge {
            message: "the bridge connection was poisoned by a panic".to_owned(),
        })
    }

    /// One request whose OK reply decodes into `T`; `on` maps the typed errors a caller
    /// handles itself (None: [`WorldError::Bridge`]).
    fn call<T: serde::de::DeserializeOwned>(
        &self,
        kind: Kind,
        body: &serde_json::Value,
        on: impl Fn(&BridgeError) -> Option<WorldError>,
    ) -> Result<T, WorldError> {
        let mut conn = self.connection()?;
        match conn.client().request(kind, body) {
            Ok(v) => Ok(v),
            Err(e) => Err(on(&e).unwrap_or_else(|| conn.describe(&e))),
        }
    }

    /// Renders the loaded sensor at the camera pose `world_from_camera` and takes the frame
    /// (held in the bridge's sample).
    fn render_frame(&self, world_from_camera: &Pose) -> Result<BridgeFrame, WorldError> {
        let t = world_from_camera.translation.vector;
        let q = world_from_camera.rotation.as_ref().coords; // [x, y, z, w]
        let body = json!({
            "position": [t.x, t.y, t.z],
            "rotation_xyzw": [q.x, q.y, q.z, q.w],
            "pose_of": "camera",
        });
        let mut conn = self.connection()?;
        let client = conn.client();
        let timeout = client.request_timeout();
        let rendered: Rendered = match client.request(Kind::Render, &body) {
            Ok(r) => r,
            Err(e) => return Err(conn.describe(&e)),
        };
        match conn.client().take_frame(
            rendered.request_id,
            rendered.seq,
            rendered.width,
            rendered.height,
            timeout,
        ) {
            Ok(f) => Ok(f),
            Err(e) => Err(conn.describe(&e)),
        }
    }

    /// Another size or a narrower field of view (frontier snapshots, GOAT image goals), cut
    /// from the sensor's frame at the same pose into `out`.
    fn cut(
        &self,
        frame: &BridgeFrame,
        intrinsics: &PinholeIntrinsics,
        out: FrameBuffers<'_>,
    ) -> Result<(), WorldError> {
        let semantic = frame.has_semantic();
        let FrameBuffers {
            rgb,
            depth_m,
            instance,
        } = out;
        crate::resample::resample(
            &self.intrinsics,
            &frame.view(),
            intrinsics,
            FrameBuffers {
                rgb,
                depth_m,
                instance: &mut *instance,
            },
        )
        .map_err(|message| WorldError::Bridge { message })?;
        if !semantic {
            instance.fill(0);
        }
        Ok(())
    }

    fn find_path(&self, from: &Point3, to: &Point3) -> Result<Vec<Point3>, WorldError> {
        let path: Path = self.call(
            Kind::FindPath,
            &json!({"start": wire(from), "end": wire(to)}),
            |e| match e {
                BridgeError::Unreachable { .. } => Some(WorldError::Unreachable),
                BridgeError::OffNavmesh { .. } => Some(WorldError::off_map(from)),
                _ => None,
            },
        )?;
        if path.points.is_empty() {
            return Err(WorldError::Unreachable);
        }
        Ok(path.points.into_iter().map(point).collect())
    }
}

impl World for HabitatWorld {
    fn scene_id(&self) -> &SceneId {
        &self.scene_id
    }

    fn navigable_area_m2(&self) -> f32 {
        self.navigable_area_m2
    }

    fn render(
        &self,
        world_from_camera: &Pose,
        intrinsics: &PinholeIntrinsics,
        out: FrameBuffers<'_>,
    ) -> Result<(), WorldError> {
        out.check(intrinsics)?;
        let frame = self.render_frame(world_from_camera)?;
        if same_camera(intrinsics, &self.intrinsics) {
            frame.copy_into(out);
            return Ok(());
        }
        self.cut(&frame, intrinsics, out)
    }

    /// The sensor's frame itself for the loaded camera (the bridge's sample, read in place by
    /// whoever takes it: no copy); another size or a narrower field of view is cut from it
    /// into a frame of its own (RGB). The bridge lets this client hold `frames.borrowed`
    /// samples at once; while all but one are lent out (the one kept for the next render),
    /// a frame for the loaded camera is copied into a frame of its own instead of failing.
    fn render_held(
        &self,
        world_from_camera: &Pose,
        intrinsics: &PinholeIntrinsics,
    ) -> Result<Option<Box<dyn HeldFrame>>, WorldError> {
        let frame = self.render_frame(world_from_camera)?;
        if same_camera(intrinsics, &self.intrinsics) {
            if self.lent.fetch_add(1, Ordering::AcqRel) + 1 < self.max_borrowed {
                return Ok(Some(Box::new(Lent {
                    frame,
                    lent: self.lent.clone(),
                })));
            }
            self.lent.fetch_sub(1, Ordering::AcqRel);
            tracing::debug!(
                max = self.max_borrowed,
                "every bridge frame but one is lent out: copying this one"
            );
            let mut view = OwnedFrame::zeroed(intrinsics);
            frame.copy_into(view.buffers());
            return Ok(Some(Box::new(view)));
        }
        let mut view = OwnedFrame::zeroed(intrinsics);
        self.cut(&frame, intrinsics, view.buffers())?;
        Ok(Some(Box::new(view)))
    }

    fn is_navigable(&self, p: &Point3) -> bool {
        let body = json!({"point": wire(p), "max_y_delta": MAX_Y_DELTA_M});
        match self.call::<Navigable>(Kind::IsNavigable, &body, |_| None) {
            Ok(n) => n.navigable,
            Err(e) => {
                tracing::warn!(error = %e, "is_navigable failed; answering false");
                false
            }
        }
    }

    fn snap_point(&self, p: &Point3) -> Result<Point3, WorldError> {
        let s: Snapped = self.call(Kind::SnapPoint, &json!({"point": wire(p)}), |e| match e {
            BridgeError::OffNavmesh { .. } => Some(WorldError::off_map(p)),
            _ => None,
        })?;
        Ok(point(s.point))
    }

    fn geodesic_distance(&self, from: &Point3, targets: &[Point3]) -> Result<f32, WorldError> {
        if targets.is_empty() {
            return Err(WorldError::Unreachable);
        }
        let ends: Vec<[f64; 3]> = targets.iter().map(wire).collect();
        let g: Geodesic = self.call(
            Kind::GeodesicDistance,
            &json!({"start": wire(from), "ends": ends}),
            |e| match e {
                BridgeError::Unreachable { .. } => Some(WorldError::Unreachable),
                BridgeError::OffNavmesh { .. } => Some(WorldError::off_map(from)),
                _ => None,
            },
        )?;
        g.distance
            .filter(|d| d.is_finite())
            .ok_or(WorldError::Unreachable)
    }

    fn shortest_path(&self, from: &Point3, to: &Point3) -> Result<Vec<Point3>, WorldError> {
        self.find_path(from, to)
    }

    fn move_towards(
        &self,
        from: &Point3,
        to: &Point3,
        max_hop_m: f32,
    ) -> Result<MoveOutcome, WorldError> {
        let points = self.find_path(from, to)?;
        Ok(walk(&points, max_hop_m.max(0.0)))
    }

    fn object(&self, id: InstanceId) -> Result<ObjectInfo, WorldError> {
        self.objects
            .iter()
            .find(|o| o.instance == id)
            .cloned()
            .ok_or(WorldError::UnknownInstance(id))
    }

    fn objects(&self) -> Vec<ObjectInfo> {
        self.objects.clone()
    }

    fn category_of(&self, id: InstanceId) -> Option<&str> {
        self.categories.get(&id).map(String::as_str)
    }
}

/// Whether two intrinsics describe the same image (sizes equal, focal lengths and principal
/// points within 1e-3 pixels: the bridge computes them in Python, the runtime in Rust).
/// A bridge frame lent out by [`World::render_held`]: counted while it lives.
#[derive(Debug)]
struct Lent {
    frame: BridgeFrame,
    lent: Arc<AtomicUsize>,
}

impl HeldFrame for Lent {
    fn view(&self) -> FrameView<'_> {
        self.frame.view()
    }
}

impl Drop for Lent {
    fn drop(&mut self) {
        self.lent.fetch_sub(1, Ordering::AcqRel);
    }
}

fn same_camera(a: &PinholeIntrinsics, b: &PinholeIntrinsics) -> bool {
    let close = |x: f32, y: f32| (x - y).abs() <= 1e-3;
    (a.width, a.height) == (b.width, b.height)
        && close(a.fx, b.fx)
        && close(a.fy, b.fy)
        && close(a.cx, b.cx)
        && close(a.cy, b.cy)
}

/// Walks `points` (a non-empty polyline) from its first point for at most `max_hop_m` metres.
fn walk(points: &[Point3], max_hop_m: f32) -> MoveOutcome {
    let Some(&first) = points.first() else {
        return MoveOutcome {
            position: Point3::origin(),
            travelled_m: 0.0,
            arrived: false,
        };
    };
    let mut position = first;
    let mut left = max_hop_m;
    let mut travelled = 0.0;
    for b in &points[1..] {
        let len = (b - position).norm();
        if len <= left {
            position = *b;
            left -= len;
            travelled += len;
        } else {
            if len > 0.0 {
                position += (b - position) * (left / len);
            }
            travelled += left;
            return MoveOutcome {
                position,
                travelled_m: travelled,
                arrived: false,
            };
        }
    }
    MoveOutcome {
        position,
        travelled_m: travelled,
        arrived: true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_walk_stops_at_the_hop_along_the_polyline() {
        let pts = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 2.0),
        ];
        let m = walk(&pts, 1.5);
        assert!(!m.arrived);
        assert!((m.travelled_m - 1.5).abs() < 1e-6);
        assert!((m.position - Point3::new(1.0, 0.0, 0.5)).norm() < 1e-6);
        let m = walk(&pts, 5.0);
        assert!(m.arrived && (m.travelled_m - 3.0).abs() < 1e-6);
        assert_eq!(m.position, pts[2]);
        assert!(walk(&pts[..1], 1.0).arrived);
    }

    #[test]
    fn scene_ids_drop_the_basis_suffix() {
        assert_eq!(
            SceneSpec::new("/d/00800-TEEsavR23oF/TEEsavR23oF.basis.glb").scene_id(),
            SceneId("TEEsavR23oF".to_owned())
        );
        assert_eq!(
            SceneSpec::new("x/room.glb").scene_id(),
            SceneId("room".to_owned())
        );
    }
}
