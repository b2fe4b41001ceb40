struct Cam { view: mat4x4<f32>, proj: mat4x4<f32>, light: vec4<f32> };
@group(0) @binding(0) var<uniform> cam: Cam;

struct VOut {
  @builtin(position) pos: vec4<f32>,
  @location(0) depth: f32,
  @location(1) @interpolate(flat) inst: u32,
  @location(2) world: vec3<f32>,
  @location(3) n: vec3<f32>,
  @location(4) @interpolate(flat) albedo: u32,
};

@vertex
fn vs(@location(0) p: vec3<f32>, @location(1) n: vec3<f32>, @location(2) inst: u32, @location(3) col: u32) -> VOut {
  var o: VOut;
  let v = cam.view * vec4<f32>(p, 1.0);
  o.pos = cam.proj * v;
  o.depth = -v.z;
  o.inst = inst;
  o.world = p;
  o.n = n;
  o.albedo = col;
  return o;
}

fn hash2(i: i32, j: i32) -> f32 {
  var h: u32 = (bitcast<u32>(i) * 0x8da6b343u) ^ (bitcast<u32>(j) * 0xd8163841u);
  h = h ^ (h >> 15u);
  h = h * 0x2c1b3c6du;
  h = h ^ (h >> 12u);
  h = h * 0x297a2d39u;
  h = h ^ (h >> 15u);
  return f32(h >> 8u) / 16777216.0;
}

fn vnoise(x: f32, y: f32) -> f32 {
  let fx = floor(x); let fy = floor(y);
  let i = i32(fx); let j = i32(fy);
  let tx = x - fx; let ty = y - fy;
  let sx = tx * tx * (3.0 - 2.0 * tx); let sy = ty * ty * (3.0 - 2.0 * ty);
  let a = hash2(i, j); let b = hash2(i + 1, j); let c = hash2(i, j + 1); let d = hash2(i + 1, j + 1);
  let top = a + (b - a) * sx; let bottom = c + (d - c) * sx;
  return top + (bottom - top) * sy;
}

fn fbm(x: f32, y: f32) -> f32 {
  return (vnoise(x, y) * 2.0 + vnoise(x * 2.03 + 17.1, y * 2.03 - 5.3)) / 3.0;
}

struct FOut {
  @location(0) rgb: vec4<f32>,
  @location(1) depth: f32,
  @location(2) inst: u32,
};

@fragment
fn fs(i: VOut) -> FOut {
  var o: FOut;
  var n = normalize(i.n);
  let an = abs(n);
  var a = i.world.x; var b = i.world.z;
  if (an.y < an.x || an.y < an.z) {
    if (an.x >= an.z) { a = i.world.z; b = i.world.y; } else { a = i.world.x; b = i.world.y; }
  }
  // A texture of the same cost as the CPU's: wood-like (fbm + sin + fine noise).
  let g = b * 22.0 + 3.0 * fbm(a * 1.3, b * 4.0);
  let stripe = 0.5 + 0.5 * sin(g * 6.2831853);
  let t = clamp(0.6 - 1.3 * stripe * stripe + 0.5 * (vnoise(a * 60.0, b * 300.0) - 0.5), -1.0, 1.0);
  let lambert = max(abs(dot(n, cam.light.xyz)), 0.0);
  let light = 0.35 + 0.65 * lambert;
  let f = max(light * (1.0 + 0.25 * t), 0.0);
  let c = vec3<f32>(f32(i.albedo & 255u), f32((i.albedo >> 8u) & 255u), f32((i.albedo >> 16u) & 255u)) / 255.0;
  o.rgb = vec4<f32>(clamp(c * f, vec3<f32>(0.0), vec3<f32>(1.0)), 1.0);
  o.depth = i.depth;
  o.inst = i.inst;
  return o;
}
