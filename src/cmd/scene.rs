//! `scope scene ...`: generate, render, map and export procedural houses.

use super::{Classify, CmdResult, bad_input};
use clap::{Args, Subcommand};
use scope_core::frame::{AgentState, camera_pose};
use scope_core::world::{World, WorldError};
use scope_core::{PinholeIntrinsics, Point3, ScopeConfig};
use scope_sim::scene::SceneSpec;
use scope_sim::scene::generate::generate;
use scope_sim::sim_world::{Frame, SimWorld};
use std::path::{Path, PathBuf};

/// Scene subcommands.
#[derive(Subcommand, Debug)]
pub enum SceneCmd {
    /// Generate a house, render views from its start, draw its top-down map and export it.
    Demo(DemoArgs),
    /// Generate a procedural house (deterministic per seed) as JSON.
    Generate(GenerateArgs),
    /// Render RGB, depth and instance images of a house from a pose.
    Render(RenderArgs),
    /// Draw the top-down map of a house (rooms, labelled objects, navigable area).
    Topdown(TopdownArgs),
    /// Export a house as binary glTF (.glb).
    Export(ExportArgs),
    /// Export every house of a dataset as an HM3D v0.2 scene folder (val/00900-<scene>/...)
    /// for habitat-sim and the bridge's stand-in.
    ExportHm3d(ExportHm3dArgs),
}

/// `scope scene demo`.
#[derive(Args, Debug)]
pub struct DemoArgs {
    /// House seed.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Output directory.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Side of the rendered views (pixels); the config's agent.image_width/height when absent.
    #[arg(long)]
    pub size: Option<u32>,
}

/// `scope scene generate`.
#[derive(Args, Debug)]
pub struct GenerateArgs {
    /// House seed.
    #[arg(long)]
    pub seed: u64,
    /// Output JSON file.
    #[arg(long)]
    pub out: PathBuf,
}

/// `scope scene render`.
#[derive(Args, Debug)]
pub struct RenderArgs {
    /// The house JSON file.
    pub house: PathBuf,
    /// Agent base pose `X,Z,YAW_DEG` on the floor (habitat frame, metres, degrees; yaw 0 looks
    /// along −z). Default: the centre of the largest room, facing −z.
    #[arg(long, value_name = "X,Z,YAW_DEG", allow_hyphen_values = true)]
    pub pose: Option<String>,
    /// Camera height above the floor (metres); agent.camera_height_m when absent.
    #[arg(long)]
    pub camera_height: Option<f32>,
    /// Camera pitch (degrees, negative looks down); agent.camera_tilt_deg when absent.
    #[arg(long, allow_hyphen_values = true)]
    pub tilt_deg: Option<f32>,
    /// Horizontal field of view (degrees); agent.hfov_deg when absent.
    #[arg(long)]
    pub hfov: Option<f32>,
    /// Image width (pixels); agent.image_width when absent.
    #[arg(long)]
    pub width: Option<u32>,
    /// Image height (pixels); agent.image_height when absent.
    #[arg(long)]
    pub height: Option<u32>,
    /// Output RGB PNG; depth and instance images are written beside it (`*.depth.png`,
    /// `*.instance.png`).
    #[arg(long)]
    pub out: PathBuf,
}

/// `scope scene topdown`.
#[derive(Args, Debug)]
pub struct TopdownArgs {
    /// The house JSON file.
    pub house: PathBuf,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Resolution (pixels per metre).
    #[arg(long, default_value_t = 40.0)]
    pub px_per_m: f32,
}

/// `scope scene export`.
#[derive(Args, Debug)]
pub struct ExportArgs {
    /// The house JSON file.
    pub house: PathBuf,
    /// Output .glb file.
    #[arg(long)]
    pub out: PathBuf,
}

/// `scope scene export-hm3d`.
#[derive(Args, Debug)]
pub struct ExportHm3dArgs {
    /// A dataset written by `scope episodes generate` (its houses are DIR/scenes/<scene>.json).
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    /// The HM3D root to write: ROOT/val/00900-<scene>/<scene>.basis.glb, .semantic.glb,
    /// .semantic.txt and .basis.navmesh (the navigable grid; see scope_sim::hm3d_export).
    #[arg(long, value_name = "ROOT")]
    pub out: PathBuf,
}

/// Runs a scene subcommand.
pub fn run(cmd: SceneCmd, cfg: &ScopeConfig) -> CmdResult {
    match cmd {
        SceneCmd::Demo(a) => demo(a, cfg),
        SceneCmd::Generate(a) => {
            let scene = generate(a.seed, &cfg.scene, &cfg.agent)
                .work_ctx(|| format!("cannot generate house {}", a.seed))?;
            create_parent(&a.out)?;
            scene
                .write(&a.out)
                .work_ctx(|| "cannot write the house".into())?;
            println!(
                "wrote {} ({} rooms, {:.0} m², {} objects)",
                a.out.display(),
                scene.rooms.len(),
                scene.floor_area_m2(),
                scene.objects.len()
            );
            Ok(())
        }
        SceneCmd::Render(a) => render(a, cfg),
        SceneCmd::Topdown(a) => {
            let world = load_world(&a.house, cfg)?;
            write_topdown(&world, &a.out, a.px_per_m)?;
            println!("wrote {}", a.out.display());
            Ok(())
        }
        SceneCmd::Export(a) => {
            let scene = read_scene(&a.house)?;
            create_parent(&a.out)?;
            scope_sim::gltf_io::export_glb(&scene, &a.out)
                .work_ctx(|| format!("cannot export {}", a.out.display()))?;
            println!("wrote {}", a.out.display());
            Ok(())
        }
        SceneCmd::ExportHm3d(a) => export_hm3d(a, cfg),
    }
}

/// The scene files of a dataset, sorted by name.
fn dataset_scenes(dataset: &Path) -> CmdResult<Vec<PathBuf>> {
    let dir = dataset.join("scenes");
    let entries = std::fs::read_dir(&dir).input_ctx(|| {
        format!(
            "cannot list {} (is {} a dataset written by `scope episodes generate`?)",
            dir.display(),
            dataset.display()
        )
    })?;
    let mut files = Vec::new();
    for entry in entries {
        let entry = entry.input_ctx(|| format!("cannot list {}", dir.display()))?;
        let path = entry.path();
        if path.extension().is_some_and(|e| e == "json") && path.is_file() {
            files.push(path);
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(bad_input(anyhow::anyhow!(
            "{}: no scene files (*.json) in it",
            dir.display()
        )));
    }
    Ok(files)
}

fn export_hm3d(a: ExportHm3dArgs, cfg: &ScopeConfig) -> CmdResult {
    let files = dataset_scenes(&a.dataset)?;
    let bar = super::episodes::progress(files.len() as u64);
    for (i, file) in files.iter().enumerate() {
        let scene = read_scene(file)?; // validated
        let paths = scope_sim::hm3d_export::export_hm3d_with_config(&scene, cfg, &a.out)
            .work_ctx(|| format!("cannot export {} as HM3D", file.display()))?;
        bar.inc(1);
        if bar.is_hidden() {
            eprintln!(
                "exported {}/{} {} -> {}",
                i + 1,
                files.len(),
                scene.scene_id,
                paths.dir.display()
            );
        }
    }
    bar.finish_and_clear();
    println!(
        "wrote {} HM3D scene folders under {}",
        files.len(),
        a.out.join("val").display()
    );
    Ok(())
}

fn read_scene(path: &Path) -> CmdResult<SceneSpec> {
    SceneSpec::read(path).input_ctx(|| format!("cannot load house {}", path.display()))
}

fn load_world(path: &Path, cfg: &ScopeConfig) -> CmdResult<SimWorld> {
    let scene = read_scene(path)?;
    SimWorld::new(scene, cfg).input_ctx(|| format!("cannot build the world of {}", path.display()))
}

fn create_parent(path: &Path) -> CmdResult {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .work_ctx(|| format!("cannot create directory {}", dir.display()))?;
    }
    Ok(())
}

/// Parses `X,Z,YAW_DEG`.
fn parse_pose(text: &str) -> CmdResult<(f32, f32, f32)> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let nums: Option<Vec<f32>> = parts
        .iter()
        .map(|p| p.parse::<f32>().ok().filter(|v| v.is_finite()))
        .collect();
    match nums.as_deref() {
        Some([x, z, yaw]) => Ok((*x, *z, *yaw)),
        _ => Err(bad_input(anyhow::anyhow!(
            "--pose `{text}`: expected three finite numbers `X,Z,YAW_DEG` (metres, metres, degrees)"
        ))),
    }
}

/// The default viewpoint: the navigable point nearest the centre of the largest room.
fn default_agent(world: &SimWorld) -> CmdResult<AgentState> {
    let scene = world.scene();
    let room = scene
        .rooms
        .iter()
        .max_by(|a, b| a.rect.area().total_cmp(&b.rect.area()))
        .ok_or_else(|| bad_input(anyhow::anyhow!("the house has no rooms")))?;
    let [cx, cz] = room.rect.center();
    let p = world
        .nav()
        .snap_point(&Point3::new(cx, scene.floor_y, cz))
        .unwrap_or(Point3::new(cx, scene.floor_y, cz));
    Ok(AgentState {
        position: p,
        yaw_rad: 0.0,
    })
}

fn render(a: RenderArgs, cfg: &ScopeConfig) -> CmdResult {
    let world = load_world(&a.house, cfg)?;
    let agent = match &a.pose {
        Some(text) => {
            let (x, z, yaw_deg) = parse_pose(text)?;
            AgentState {
                position: Point3::new(x, world.scene().floor_y, z),
                yaw_rad: yaw_deg.to_radians(),
            }
        }
        None => default_agent(&world)?,
    };
    let width = a.width.unwrap_or(cfg.agent.image_width);
    let height = a.height.unwrap_or(cfg.agent.image_height);
    let hfov = a.hfov.unwrap_or(cfg.agent.hfov_deg);
    let k = PinholeIntrinsics::from_hfov(width, height, hfov)
        .input_ctx(|| "invalid image size or field of view".into())?;
    let pose = camera_pose(
        &agent.position,
        agent.yaw_rad,
        a.camera_height.unwrap_or(cfg.agent.camera_height_m),
        a.tilt_deg.unwrap_or(cfg.agent.camera_tilt_deg).to_radians(),
    );
    let frame = render_frame(&world, &pose, &k)
        .input_ctx(|| format!("cannot render {} from that pose", a.house.display()))?;
    create_parent(&a.out)?;
    let written = save_frame(&frame, &a.out)?;
    for p in written {
        println!("wrote {}", p.display());
    }
    Ok(())
}

/// Renders one view of `world` from a camera pose into a new frame.
fn render_frame(
    world: &SimWorld,
    pose: &scope_core::Pose,
    k: &PinholeIntrinsics,
) -> Result<Frame, WorldError> {
    let mut frame = Frame::zeroed(*k);
    world.render(pose, k, frame.buffers())?;
    Ok(frame)
}

/// Writes RGB to `rgb_path` and depth/instance images beside it; returns the paths written.
fn save_frame(frame: &Frame, rgb_path: &Path) -> CmdResult<Vec<PathBuf>> {
    let stem = rgb_path.with_extension("");
    let depth_path = PathBuf::from(format!("{}.depth.png", stem.display()));
    let inst_path = PathBuf::from(format!("{}.instance.png", stem.display()));
    let (w, h) = (frame.intrinsics.width, frame.intrinsics.height);
    scope_sim::render::save_rgb_png(rgb_path, &frame.rgb, w, h)
        .work_ctx(|| "cannot save the RGB image".into())?;
    scope_sim::render::save_depth_png(&depth_path, &frame.depth_m, w, h)
        .work_ctx(|| "cannot save the depth image".into())?;
    scope_sim::render::save_instance_png(&inst_path, &frame.instance, w, h)
        .work_ctx(|| "cannot save the instance image".into())?;
    Ok(vec![rgb_path.to_owned(), depth_path, inst_path])
}

fn write_topdown(world: &SimWorld, out: &Path, px_per_m: f32) -> CmdResult {
    if !(px_per_m.is_finite() && px_per_m > 0.0 && px_per_m <= 400.0) {
        return Err(bad_input(anyhow::anyhow!(
            "--px-per-m {px_per_m}: must be in (0, 400]"
        )));
    }
    let mask = world.nav().topdown_mask();
    let img = scope_sim::topdown::render_topdown(world.scene(), Some(&mask), px_per_m);
    create_parent(out)?;
    img.save(out)
        .work_ctx(|| format!("cannot write {}", out.display()))?;
    Ok(())
}

fn demo(a: DemoArgs, cfg: &ScopeConfig) -> CmdResult {
    let scene = generate(a.seed, &cfg.scene, &cfg.agent)
        .work_ctx(|| format!("cannot generate house {}", a.seed))?;
    std::fs::create_dir_all(&a.out).work_ctx(|| format!("cannot create {}", a.out.display()))?;
    let house = a.out.join("house.json");
    scene
        .write(&house)
        .work_ctx(|| "cannot write the house".into())?;
    let world = SimWorld::new(scene, cfg).work_ctx(|| "cannot build the world".into())?;
    let agent = default_agent(&world)?;
    let (w, h) = match a.size {
        Some(s) => (s, s),
        None => (cfg.agent.image_width, cfg.agent.image_height),
    };
    let k = PinholeIntrinsics::from_hfov(w, h, cfg.agent.hfov_deg)
        .input_ctx(|| "invalid --size".into())?;
    let mut written = vec![house];
    // The reference's first step: 7 views 40° apart centred on the heading.
    for (i, off_deg) in [-120.0f32, -80.0, -40.0, 0.0, 40.0, 80.0, 120.0]
        .iter()
        .enumerate()
    {
        let pose = agent.camera_pose(
            cfg.agent.camera_height_m,
            off_deg.to_radians(),
            cfg.agent.camera_tilt_deg.to_radians(),
        );
        let frame = render_frame(&world, &pose, &k).work_ctx(|| "cannot render a view".into())?;
        written.extend(save_frame(
            &frame,
            &a.out.join(format!("view{i}_{off_deg:+.0}deg.png")),
        )?);
    }
    let map = a.out.join("topdown.png");
    write_topdown(&world, &map, 40.0)?;
    written.push(map);
    let glb = a.out.join("house.glb");
    scope_sim::gltf_io::export_glb(world.scene(), &glb).work_ctx(|| "cannot export glb".into())?;
    written.push(glb);
    let s = world.scene();
    println!(
        "house {} : {} rooms, {:.0} m² floor, {:.0} m² navigable, {} objects of {} categories",
        s.scene_id,
        s.rooms.len(),
        s.floor_area_m2(),
        world.navigable_area_m2(),
        s.objects.len(),
        s.objects
            .iter()
            .map(|o| o.category.as_str())
            .collect::<std::collections::BTreeSet<_>>()
            .len()
    );
    println!(
        "agent at ({:.2}, {:.2}) facing −z, camera {:.1} m, tilt {:.0}°, {}x{} px, hfov {:.0}°",
        agent.position.x,
        agent.position.z,
        cfg.agent.camera_height_m,
        cfg.agent.camera_tilt_deg,
        w,
        h,
        cfg.agent.hfov_deg
    );
    for p in written {
        println!("wrote {}", p.display());
    }
    Ok(())
}
