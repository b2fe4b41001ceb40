//! The GPU candidate of issue 16, measured beside our rasterizer: the CPU time of an RGB +
//! planar depth + instance view of house 7 (seed 7, the render bench's house and poses: each
//! room's centre, 1.5 m high, tilted −30°, hfov 120°) through wgpu on Vulkan — on machines
//! without a GPU, Mesa's lavapipe (Debian `mesa-vulkan-drivers`) — read back to host memory.
//!
//! Not part of the workspace (wgpu and naga would double a clean build on 2 cores); run it by
//! hand:
//!
//! ```sh
//! scope scene generate --seed 7 --out house7.json && scope scene export house7.json --out house7.glb
//! cargo run --release --manifest-path benches/wgpu-probe/Cargo.toml -- 1280 house7.glb house7.json
//! ```
//!
//! The fragment shader computes planar depth, the flat instance id and a colour of the CPU
//! renderer's cost (Lambert, and the wood texture: value-noise fbm, a sine and fine noise, our
//! own noise ported to WGSL), so the figure compares like with like. Triangles come from the
//! exported glb (16-sided cylinders). It prints the wall and process CPU time (all threads,
//! lavapipe's included) per view, the three planes read back into host buffers included.

use bytemuck::{Pod, Zeroable};
use std::time::Instant;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Vertex {
    p: [f32; 3],
    n: [f32; 3],
    inst: u32,
    col: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Cam {
    view: [[f32; 4]; 4],
    proj: [[f32; 4]; 4],
    light: [f32; 4],
}

/// CPU time of the whole process (all threads), seconds.
fn cpu() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid timespec to write; the clock id is a constant.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn load(path: &str) -> Vec<Vertex> {
    let (doc, buffers, _) = gltf::import(path).unwrap();
    let mut out = Vec::new();
    for (ni, node) in doc.nodes().enumerate() {
        let t = node.transform().decomposed().0;
        let Some(mesh) = node.mesh() else { continue };
        for prim in mesh.primitives() {
            let c = prim.material().pbr_metallic_roughness().base_color_factor();
            let srgb = |l: f32| {
                let s = if l <= 0.0031308 { 12.92 * l } else { 1.055 * l.powf(1.0 / 2.4) - 0.055 };
                (s * 255.0).round().clamp(0.0, 255.0) as u32
            };
            let col = srgb(c[0]) | (srgb(c[1]) << 8) | (srgb(c[2]) << 16);
            let r = prim.reader(|b| Some(&buffers[b.index()]));
            let pos: Vec<[f32; 3]> = r.read_positions().unwrap().collect();
            let nor: Vec<[f32; 3]> = r.read_normals().unwrap().collect();
            let idx: Vec<u32> = r.read_indices().unwrap().into_u32().collect();
            for i in idx {
                let p = pos[i as usize];
                out.push(Vertex {
                    p: [p[0] + t[0], p[1] + t[1], p[2] + t[2]],
                    n: nor[i as usize],
                    inst: ni as u32 + 1,
                    col,
                });
            }
        }
    }
    out
}

/// View matrix of a camera at (x, y, z) with yaw (about +y) then tilt (about x).
fn view(x: f32, y: f32, z: f32, yaw: f32, tilt: f32) -> [[f32; 4]; 4] {
    let (sy, cy) = yaw.sin_cos();
    let (st, ct) = tilt.sin_cos();
    // R = Ry(yaw) * Rx(tilt), rows.
    let ry = [[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]];
    let rx = [[1.0, 0.0, 0.0], [0.0, ct, -st], [0.0, st, ct]];
    let mut r = [[0.0f32; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] = (0..3).map(|k| ry[i][k] * rx[k][j]).sum();
        }
    }
    // view = [R^T | -R^T t], column-major: column c row r = R^T[r][c] = R[c][r].
    let t = [x, y, z];
    let mut m = [[0.0; 4]; 4];
    for c in 0..3 {
        for rr in 0..3 {
            m[c][rr] = r[c][rr];
        }
    }
    for rr in 0..3 {
        m[3][rr] = -(0..3).map(|k| r[k][rr] * t[k]).sum::<f32>();
    }
    m[3][3] = 1.0;
    m
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let size: u32 = args.get(1).map_or(1280, |s| s.parse().expect("a size in pixels"));
    let glb = args.get(2).map_or("house7.glb", String::as_str);
    let house = args.get(3).map_or("house7.json", String::as_str);
    let verts = load(glb);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(house).unwrap()).unwrap();
    let floor = json["floor_y"].as_f64().unwrap() as f32;
    let mut poses = Vec::new();
    for (i, room) in json["rooms"].as_array().unwrap().iter().take(4).enumerate() {
        let mn = &room["rect"]["min"];
        let mx = &room["rect"]["max"];
        let cx = (mn[0].as_f64().unwrap() + mx[0].as_f64().unwrap()) as f32 / 2.0;
        let cz = (mn[1].as_f64().unwrap() + mx[1].as_f64().unwrap()) as f32 / 2.0;
        poses.push(view(cx, floor + 1.5, cz, i as f32 * std::f32::consts::FRAC_PI_2, (-30f32).to_radians()));
    }
    let instance = wgpu::Instance::new(&wgpu::InstanceDescriptor {
        backends: wgpu::Backends::VULKAN,
        ..Default::default()
    });
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default())).unwrap();
    let info = adapter.get_info();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor::default())).unwrap();
    println!("adapter: {} ({:?}, driver {} {}), {} triangles, {size}²", info.name, info.device_type, info.driver, info.driver_info, verts.len() / 3);

    use wgpu::util::DeviceExt;
    let vbuf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: None,
        contents: bytemuck::cast_slice(&verts),
        usage: wgpu::BufferUsages::VERTEX,
    });
    let (w, h) = (size, size);
    let hfov = 120f32.to_radians();
    let f = (w as f32 / 2.0) / (hfov / 2.0).tan();
    let (near, far) = (0.005f32, 100.0f32);
    let mut proj = [[0.0f32; 4]; 4];
    proj[0][0] = f / (w as f32 / 2.0);
    proj[1][1] = f / (h as f32 / 2.0);
    proj[2][2] = far / (near - far);
    proj[2][3] = -1.0;
    proj[3][2] = near * far / (near - far);
    let ubuf = device.create_buffer(&wgpu::BufferDescriptor {
        label: None,
        size: std::mem::size_of::<Cam>() as u64,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let bgl = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: None,
        entries: &[wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
            ty: wgpu::BindingType::Buffer { ty: wgpu::BufferBindingType::Uniform, has_dynamic_offset: false, min_binding_size: None },
            count: None,
        }],
    });
    let bg = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: None,
        layout: &bgl,
        entries: &[wgpu::BindGroupEntry { binding: 0, resource: ubuf.as_entire_binding() }],
    });
    let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: None,
        source: wgpu::ShaderSource::Wgsl(include_str!("shader.wgsl").into()),
    });
    let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor { label: None, bind_group_layouts: &[&bgl], push_constant_ranges: &[] });
    let formats = [wgpu::TextureFormat::Rgba8Unorm, wgpu::TextureFormat::R32Float, wgpu::TextureFormat::R32Uint];
    let targets: Vec<Option<wgpu::ColorTargetState>> = formats.iter().map(|f| Some(wgpu::ColorTargetState { format: *f, blend: None, write_mask: wgpu::ColorWrites::ALL })).collect();
    let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: None,
        layout: Some(&layout),
        vertex: wgpu::VertexState {
            module: &shader,
            entry_point: Some("vs"),
            compilation_options: Default::default(),
            buffers: &[wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<Vertex>() as u64,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Uint32, 3 => Uint32],
            }],
        },
        primitive: wgpu::PrimitiveState { cull_mode: None, ..Default::default() },
        depth_stencil: Some(wgpu::DepthStencilState {
            format: wgpu::TextureFormat::Depth32Float,
            depth_write_enabled: true,
            depth_compare: wgpu::CompareFunction::Less,
            stencil: Default::default(),
            bias: Default::default(),
        }),
        multisample: Default::default(),
        fragment: Some(wgpu::FragmentState { module: &shader, entry_point: Some("fs"), compilation_options: Default::default(), targets: &targets }),
        multiview: None,
        cache: None,
    });
    let ext = wgpu::Extent3d { width: w, height: h, depth_or_array_layers: 1 };
    let mk = |format, usage| device.create_texture(&wgpu::TextureDescriptor { label: None, size: ext, mip_level_count: 1, sample_count: 1, dimension: wgpu::TextureDimension::D2, format, usage, view_formats: &[] });
    let color: Vec<wgpu::Texture> = formats.iter().map(|f| mk(*f, wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC)).collect();
    let depth = mk(wgpu::TextureFormat::Depth32Float, wgpu::TextureUsages::RENDER_ATTACHMENT);
    let cviews: Vec<wgpu::TextureView> = color.iter().map(|t| t.create_view(&Default::default())).collect();
    let dview = depth.create_view(&Default::default());
    let readback: Vec<wgpu::Buffer> = (0..3).map(|_| device.create_buffer(&wgpu::BufferDescriptor { label: None, size: (w * h * 4) as u64, usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ, mapped_at_creation: false })).collect();
    let mut host = vec![vec![0u8; (w * h * 4) as usize]; 3];

    let mut frame = |view_m: &[[f32; 4]; 4]| {
        let cam = Cam { view: *view_m, proj, light: [0.35, 0.85, 0.4, 0.0] };
        queue.write_buffer(&ubuf, 0, bytemuck::bytes_of(&cam));
        let mut enc = device.create_command_encoder(&Default::default());
        {
            let atts: Vec<Option<wgpu::RenderPassColorAttachment>> = cviews.iter().map(|v| Some(wgpu::RenderPassColorAttachment { view: v, depth_slice: None, resolve_target: None, ops: wgpu::Operations { load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT), store: wgpu::StoreOp::Store } })).collect();
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: None,
                color_attachments: &atts,
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment { view: &dview, depth_ops: Some(wgpu::Operations { load: wgpu::LoadOp::Clear(1.0), store: wgpu::StoreOp::Discard }), stencil_ops: None }),
                timestamp_writes: None,
                occlusion_query_set: None,
            });
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bg, &[]);
            pass.set_vertex_buffer(0, vbuf.slice(..));
            pass.draw(0..verts.len() as u32, 0..1);
        }
        for (t, b) in color.iter().zip(&readback) {
            enc.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo { texture: t, mip_level: 0, origin: wgpu::Origin3d::ZERO, aspect: wgpu::TextureAspect::All },
                wgpu::TexelCopyBufferInfo { buffer: b, layout: wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(w * 4), rows_per_image: Some(h) } },
                ext,
            );
        }
        queue.submit([enc.finish()]);
        for b in &readback {
            b.slice(..).map_async(wgpu::MapMode::Read, |r| r.unwrap());
        }
        device.poll(wgpu::PollType::wait_indefinitely()).unwrap();
        for (b, hst) in readback.iter().zip(host.iter_mut()) {
            hst.copy_from_slice(&b.slice(..).get_mapped_range());
            b.unmap();
        }
    };
    for p in &poses {
        frame(p);
    }
    let n = 20;
    let (c0, t0) = (cpu(), Instant::now());
    for i in 0..n {
        frame(&poses[i % poses.len()]);
    }
    let (c1, t1) = (cpu(), t0.elapsed());
    let seen = host[2].chunks_exact(4).filter(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) != 0).count();
    println!(
        "{size}²: {:.1} ms per view wall, {:.1} ms of CPU per view (all threads, readback of the 3 planes to host included); last view: {:.1} % of pixels see a surface",
        t1.as_secs_f64() * 1e3 / n as f64,
        (c1 - c0) * 1e3 / n as f64,
        100.0 * seen as f64 / (w * h) as f64
    );
}
