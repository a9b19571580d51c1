//! A CPU software rasteriser for RGB-D frames of triangle meshes, seen through a pinhole camera.
//!
//! Pipeline per frame: (1) vertices to the camera's optical frame (+x right, +y down, +z forward),
//! shaded there (Lambert diffuse + Blinn-Phong specular under a headlight at the optical centre,
//! evaluated per vertex); (2) triangles projected, back faces culled, snapped to a fixed-point
//! grid of 1/16 pixel and binned into bands of [`BAND_ROWS`] rows; (3) the bands rasterised in
//! parallel (rayon), each one's triangles in their input order, with exact integer edge
//! functions and a top-left fill rule (shared edges are neither doubled nor cracked), attributes
//! interpolated perspective-correctly, and a z-buffer on 1/z.
//!
//! Depth is the distance along the optical axis (camera z, not the ray length) in millimetres,
//! rounded, as u16; 0 where nothing is hit or the hit is beyond `z_far`. Pixel centres sit at
//! (i + 0.5, j + 0.5), as the scene camera's K assumes. Triangles with a vertex nearer than
//! `z_near` are dropped (no clipping): the scripted scenes keep everything in front of the camera.
//!
//! Deterministic: the same inputs give the same bytes whatever the thread count (each band is
//! written by one task; ties in depth keep the earlier triangle).

use rayon::prelude::*;
use surgforge_mesh::Mesh;
use surgforge_scene::camera::Camera;

use crate::pose::Rigid;

/// Rows per band: the unit of parallel work.
pub const BAND_ROWS: usize = 8;
/// Sub-pixel bits of the fixed-point grid.
const SUB_BITS: u32 = 4;
const SUB: f32 = (1 << SUB_BITS) as f32;
/// Vertices beyond ±2^22 pixels are not rasterised (keeps the edge products inside i64).
const GUARD_PX: f32 = 4_194_304.0;

/// A triangle mesh ready to draw: f32 positions (millimetres, the mesh's own frame) with unit
/// vertex normals.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RenderMesh {
    pub positions: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    /// Counter-clockwise seen from outside (the mesh stage's convention).
    pub triangles: Vec<[u32; 3]>,
}

fn face_normal(p: [[f64; 3]; 3]) -> [f64; 3] {
    let u = [p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]];
    let v = [p[2][0] - p[0][0], p[2][1] - p[0][1], p[2][2] - p[0][2]];
    [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]
}

fn unit32(n: [f64; 3]) -> [f32; 3] {
    let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    if l > 0.0 { n.map(|x| (x / l) as f32) } else { [0.0, 0.0, 0.0] }
}

impl RenderMesh {
    /// Smooth shading: area-weighted vertex normals. Triangles with an index out of range are
    /// left out.
    pub fn smooth(mesh: &Mesh) -> Self {
        let nv = mesh.vertices.len();
        let triangles: Vec<[u32; 3]> =
            mesh.triangles.iter().copied().filter(|t| t.iter().all(|&i| (i as usize) < nv)).collect();
        let mut acc = vec![[0.0f64; 3]; nv];
        for t in &triangles {
            let n = face_normal(t.map(|i| mesh.vertices[i as usize]));
            for &i in t {
                let a = &mut acc[i as usize];
                for k in 0..3 {
                    a[k] += n[k];
                }
            }
        }
        Self {
            positions: mesh.vertices.iter().map(|p| p.map(|x| x as f32)).collect(),
            normals: acc.into_iter().map(unit32).collect(),
            triangles,
        }
    }

    /// Flat shading: each triangle gets its own three vertices with the face normal.
    pub fn flat(mesh: &Mesh) -> Self {
        let nv = mesh.vertices.len();
        let mut out = RenderMesh::default();
        for t in mesh.triangles.iter().filter(|t| t.iter().all(|&i| (i as usize) < nv)) {
            let p = t.map(|i| mesh.vertices[i as usize]);
            let n = unit32(face_normal(p));
            let base = out.positions.len() as u32;
            for q in p {
                out.positions.push(q.map(|x| x as f32));
                out.normals.push(n);
            }
            out.triangles.push([base, base + 1, base + 2]);
        }
        out
    }

    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }
}

/// Surface appearance: linear RGB albedo in [0, 1] and a specular lobe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shading {
    pub albedo: [f32; 3],
    /// Specular intensity (0 = Lambert only).
    pub specular: f32,
    /// Blinn-Phong exponent.
    pub shininess: f32,
}

impl Shading {
    pub fn lambert(albedo: [f32; 3]) -> Self {
        Self { albedo, specular: 0.0, shininess: 1.0 }
    }
}

/// One mesh placed in the scene: the mesh's frame → scene frame.
#[derive(Debug, Clone, Copy)]
pub struct DrawItem<'a> {
    pub mesh: &'a RenderMesh,
    pub pose: Rigid,
    pub shading: Shading,
    /// Draw back faces too (open meshes).
    pub double_sided: bool,
    /// Per-vertex albedo (one per mesh vertex), replacing `shading.albedo` where given: the burnt
    /// incision and the wound bed are painted this way.
    pub albedo: Option<&'a [[f32; 3]]>,
}

impl<'a> DrawItem<'a> {
    /// A mesh with one shading, single-sided.
    pub fn new(mesh: &'a RenderMesh, pose: Rigid, shading: Shading) -> Self {
        DrawItem { mesh, pose, shading, double_sided: false, albedo: None }
    }
}

/// The pinhole view: intrinsics (pixels), the scene → optical frame transform, clip depths (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Scene frame → camera optical frame.
    pub scene_to_camera: Rigid,
    pub z_near: f64,
    pub z_far: f64,
}

impl View {
    /// The view of a scene camera (its K, pose and image size).
    pub fn of_camera(camera: &Camera, z_near: f64, z_far: f64) -> Self {
        let camera_to_scene = Rigid::new(camera.rotation, camera.position);
        View {
            width: camera.width,
            height: camera.height,
            fx: camera.fx,
            fy: camera.fy,
            cx: camera.cx,
            cy: camera.cy,
            scene_to_camera: camera_to_scene.inverse(),
            z_near,
            z_far,
        }
    }
}

/// Lighting shared by every item.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lighting {
    pub ambient: f32,
    pub diffuse: f32,
    /// RGB8 where nothing is hit.
    pub background: [u8; 3],
    /// Unit direction from the surface toward a distant light, in the camera's optical frame;
    /// `None`: a headlight at the optical centre (the endoscope's own light).
    pub direction: Option<[f32; 3]>,
    /// Light colour, multiplying the diffuse and specular terms (white = [1, 1, 1]).
    pub colour: [f32; 3],
}

impl Default for Lighting {
    fn default() -> Self {
        Self { ambient: 0.18, diffuse: 0.85, background: [12, 10, 14], direction: None, colour: [1.0; 3] }
    }
}

/// One rendered frame: row-major, top row first.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RgbdFrame {
    pub width: u32,
    pub height: u32,
    /// `width · height · 3` bytes, RGB8.
    pub rgb: Vec<u8>,
    /// `width · height` millimetres along the optical axis; 0 = no hit.
    pub depth_mm: Vec<u16>,
}

/// A vertex after the vertex stage: fixed-point screen position, 1/z, shaded colour × 1/z.
#[derive(Debug, Clone, Copy, Default)]
struct ScreenVertex {
    x: i64,
    y: i64,
    inv_z: f32,
    rgb_over_z: [f32; 3],
    /// In front of the near plane and inside the guard band.
    ok: bool,
}

/// A triangle set up for rasterisation: vertices ordered so that the signed area is positive.
#[derive(Debug, Clone, Copy)]
struct Prepared {
    v: [ScreenVertex; 3],
    area: i64,
    /// Pixel bounds, inclusive.
    x0: u32,
    y0: u32,
    x1: u32,
    y1: u32,
    /// The index of its draw item.
    item: u16,
}

/// Reusable buffers; one per rendering thread of the caller.
#[derive(Debug, Default)]
pub struct Rasteriser {
    vertices: Vec<ScreenVertex>,
    triangles: Vec<Prepared>,
    bins: Vec<Vec<u32>>,
    inv_z: Vec<f32>,
    /// Per pixel, the index of the draw item seen there (`u16::MAX`: nothing).
    item_ids: Vec<u16>,
}

fn edge(a: &ScreenVertex, b: &ScreenVertex, px: i64, py: i64) -> i64 {
    (b.x - a.x) * (py - a.y) - (b.y - a.y) * (px - a.x)
}

/// Whether a pixel centre exactly on edge a → b belongs to the triangle (for positive area in
/// x-right, y-down coordinates). Reversing the edge flips the answer, so that of two triangles
/// sharing the edge exactly one takes the pixel.
fn owns_edge(a: &ScreenVertex, b: &ScreenVertex) -> bool {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    dy < 0 || (dy == 0 && dx > 0)
}

impl Rasteriser {
    pub fn new() -> Self {
        Self::default()
    }

    /// Renders `items` from `view` into `out` (resized to the view).
    pub fn render(&mut self, view: &View, items: &[DrawItem<'_>], lighting: &Lighting, out: &mut RgbdFrame) {
        let (w, h) = (view.width as usize, view.height as usize);
        out.width = view.width;
        out.height = view.height;
        out.rgb.clear();
        out.rgb.resize(w * h * 3, 0);
        out.depth_mm.clear();
        out.depth_mm.resize(w * h, 0);
        self.inv_z.clear();
        self.inv_z.resize(w * h, 0.0);
        self.item_ids.clear();
        self.item_ids.resize(w * h, u16::MAX);
        if w == 0 || h == 0 {
            return;
        }
        self.vertex_stage(view, items, lighting);
        self.triangle_stage(view, items);
        self.bin(h);
        self.raster_stage(view, lighting, out);
    }

    /// Per pixel of the last frame, the index (into the items drawn) of the item seen there;
    /// `u16::MAX` where nothing was hit.
    pub fn item_ids(&self) -> &[u16] {
        &self.item_ids
    }

    fn vertex_stage(&mut self, view: &View, items: &[DrawItem<'_>], lighting: &Lighting) {
        self.vertices.clear();
        let (fx, fy, cx, cy) = (view.fx as f32, view.fy as f32, view.cx as f32, view.cy as f32);
        let z_near = view.z_near as f32;
        for item in items {
            let m = view.scene_to_camera.compose(&item.pose);
            let r: [[f32; 3]; 3] = m.rotation.map(|row| row.map(|x| x as f32));
            let t: [f32; 3] = m.translation.map(|x| x as f32);
            let s = item.shading;
            let (amb, dif) = (lighting.ambient, lighting.diffuse);
            let mesh = item.mesh;
            let double = item.double_sided;
            let (light, tint) = (lighting.direction, lighting.colour);
            let albedo = item.albedo.filter(|a| a.len() == mesh.positions.len());
            let shade = |(i, (p, n)): (usize, (&[f32; 3], &[f32; 3]))| -> ScreenVertex {
                let c = [
                    r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + t[0],
                    r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + t[1],
                    r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + t[2],
                ];
                let nc = [
                    r[0][0] * n[0] + r[0][1] * n[1] + r[0][2] * n[2],
                    r[1][0] * n[0] + r[1][1] * n[1] + r[1][2] * n[2],
                    r[2][0] * n[0] + r[2][1] * n[1] + r[2][2] * n[2],
                ];
                if c[2] < z_near {
                    return ScreenVertex::default();
                }
                let len = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
                let a = albedo.map_or(s.albedo, |a| a[i]);
                let rgb = match light {
                    // Headlight: the light and the eye both sit at the optical centre, so the
                    // Blinn-Phong half vector is the direction to the eye.
                    None => {
                        let mut ndl = -(nc[0] * c[0] + nc[1] * c[1] + nc[2] * c[2]) / len;
                        if double {
                            ndl = ndl.abs();
                        }
                        let ndl = ndl.max(0.0);
                        let spec = s.specular * ndl.powf(s.shininess);
                        std::array::from_fn(|k| (a[k] * (amb + dif * ndl * tint[k]) + spec * tint[k]).min(1.0))
                    }
                    Some(l) => {
                        let eye = c.map(|x| -x / len);
                        let mut ndl = nc[0] * l[0] + nc[1] * l[1] + nc[2] * l[2];
                        let mut sign = 1.0;
                        if double && nc[0] * eye[0] + nc[1] * eye[1] + nc[2] * eye[2] < 0.0 {
                            ndl = -ndl;
                            sign = -1.0;
                        }
                        let ndl = ndl.max(0.0);
                        let h = [l[0] + eye[0], l[1] + eye[1], l[2] + eye[2]];
                        let hl = (h[0] * h[0] + h[1] * h[1] + h[2] * h[2]).sqrt().max(1e-12);
                        let ndh = (sign * (nc[0] * h[0] + nc[1] * h[1] + nc[2] * h[2]) / hl).max(0.0);
                        let spec = if ndl > 0.0 { s.specular * ndh.powf(s.shininess) } else { 0.0 };
                        std::array::from_fn(|k| (a[k] * (amb + dif * ndl * tint[k]) + spec * tint[k]).min(1.0))
                    }
                };
                let inv_z = 1.0 / c[2];
                let sx = fx * c[0] * inv_z + cx;
                let sy = fy * c[1] * inv_z + cy;
                if !(sx.abs() < GUARD_PX && sy.abs() < GUARD_PX) {
                    return ScreenVertex::default();
                }
                ScreenVertex {
                    x: (sx * SUB).round() as i64,
                    y: (sy * SUB).round() as i64,
                    inv_z,
                    rgb_over_z: rgb.map(|v| v * inv_z),
                    ok: true,
                }
            };
            self.vertices.par_extend(
                mesh.positions.par_iter().zip(mesh.normals.par_iter()).enumerate().with_min_len(2048).map(shade),
            );
        }
    }

    fn triangle_stage(&mut self, view: &View, items: &[DrawItem<'_>]) {
        self.triangles.clear();
        let (wmax, hmax) = (view.width as i64 - 1, view.height as i64 - 1);
        let half = 1i64 << (SUB_BITS - 1);
        let mut base = 0usize;
        for (index, item) in items.iter().enumerate() {
            let index = index.min(u16::MAX as usize - 1) as u16;
            let verts = &self.vertices[base..base + item.mesh.positions.len()];
            let double = item.double_sided;
            let prepare = |t: &[u32; 3]| -> Option<Prepared> {
                let mut v = t.map(|i| verts[i as usize]);
                if !v.iter().all(|v| v.ok) {
                    return None;
                }
                let mut area = edge(&v[0], &v[1], v[2].x, v[2].y);
                // Front faces (counter-clockwise seen from outside) have negative area in
                // x-right, y-down pixels.
                if area == 0 || (area > 0 && !double) {
                    return None;
                }
                if area < 0 {
                    v.swap(1, 2);
                    area = -area;
                }
                // Pixel j's centre is (j + 0.5) · SUB: the bounds are the centres covered.
                let lo = |a: i64| (a - half + (1 << SUB_BITS) - 1).div_euclid(1 << SUB_BITS);
                let hi = |a: i64| (a - half).div_euclid(1 << SUB_BITS);
                let xs = v.map(|v| v.x);
                let ys = v.map(|v| v.y);
                let x0 = lo(*xs.iter().min()?).max(0);
                let x1 = hi(*xs.iter().max()?).min(wmax);
                let y0 = lo(*ys.iter().min()?).max(0);
                let y1 = hi(*ys.iter().max()?).min(hmax);
                if x0 > x1 || y0 > y1 {
                    return None;
                }
                Some(Prepared { v, area, x0: x0 as u32, y0: y0 as u32, x1: x1 as u32, y1: y1 as u32, item: index })
            };
            self.triangles.par_extend(item.mesh.triangles.par_iter().with_min_len(4096).filter_map(prepare));
            base += item.mesh.positions.len();
        }
    }

    fn bin(&mut self, height: usize) {
        let bands = height.div_ceil(BAND_ROWS);
        self.bins.resize_with(bands, Vec::new);
        self.bins.truncate(bands);
        self.bins.iter_mut().for_each(Vec::clear);
        for (i, t) in self.triangles.iter().enumerate() {
            for b in t.y0 as usize / BAND_ROWS..=t.y1 as usize / BAND_ROWS {
                self.bins[b].push(i as u32);
            }
        }
    }

    fn raster_stage(&mut self, view: &View, lighting: &Lighting, out: &mut RgbdFrame) {
        let w = view.width as usize;
        let inv_far = 1.0 / view.z_far as f32;
        let tris = &self.triangles;
        let bins = &self.bins;
        out.rgb
            .par_chunks_mut(BAND_ROWS * w * 3)
            .zip(out.depth_mm.par_chunks_mut(BAND_ROWS * w))
            .zip(self.inv_z.par_chunks_mut(BAND_ROWS * w))
            .zip(self.item_ids.par_chunks_mut(BAND_ROWS * w))
            .enumerate()
            .for_each(|(band, (((rgb, depth), zbuf), ids))| {
                let row0 = band * BAND_ROWS;
                let rows = zbuf.len() / w;
                for &ti in &bins[band] {
                    raster_triangle(&tris[ti as usize], row0, rows, w, inv_far, rgb, zbuf, ids);
                }
                for ((px, d), &iz) in rgb.chunks_exact_mut(3).zip(depth.iter_mut()).zip(zbuf.iter()) {
                    if iz > 0.0 {
                        let z = (1.0 / f64::from(iz)).round();
                        *d = if z <= f64::from(u16::MAX) { z as u16 } else { 0 };
                    } else {
                        px.copy_from_slice(&lighting.background);
                    }
                }
            });
    }
}

#[inline]
#[allow(clippy::too_many_arguments)]
fn raster_triangle(
    t: &Prepared,
    row0: usize,
    rows: usize,
    w: usize,
    inv_far: f32,
    rgb: &mut [u8],
    zbuf: &mut [f32],
    ids: &mut [u16],
) {
    let ya = (t.y0 as usize).max(row0);
    let yb = (t.y1 as usize).min(row0 + rows - 1);
    if ya > yb {
        return;
    }
    let [a, b, c] = &t.v;
    // Edge k is opposite vertex k; its value is vertex k's barycentric weight × area.
    let edges = [(b, c), (c, a), (a, b)];
    let own = edges.map(|(p, q)| owns_edge(p, q));
    // Stepping one pixel in x changes edge(p, q) by −(q.y − p.y) · SUB, in y by (q.x − p.x) · SUB.
    let step_x = edges.map(|(p, q)| -(q.y - p.y) << SUB_BITS);
    let inv_area = 1.0 / t.area as f32;
    let half = 1i64 << (SUB_BITS - 1);
    let px0 = ((t.x0 as i64) << SUB_BITS) + half;
    for y in ya..=yb {
        let py = ((y as i64) << SUB_BITS) + half;
        let mut e = edges.map(|(p, q)| edge(p, q, px0, py));
        let row = (y - row0) * w;
        for x in t.x0 as usize..=t.x1 as usize {
            let inside = (0..3).all(|k| e[k] > 0 || (e[k] == 0 && own[k]));
            if inside {
                let l = [e[0] as f32 * inv_area, e[1] as f32 * inv_area, e[2] as f32 * inv_area];
                let iz = l[0] * a.inv_z + l[1] * b.inv_z + l[2] * c.inv_z;
                let i = row + x;
                if iz > zbuf[i] && iz >= inv_far {
                    zbuf[i] = iz;
                    ids[i] = t.item;
                    let z = 1.0 / iz;
                    for k in 0..3 {
                        let v = (l[0] * a.rgb_over_z[k] + l[1] * b.rgb_over_z[k] + l[2] * c.rgb_over_z[k]) * z;
                        rgb[3 * i + k] = (v * 255.0 + 0.5).clamp(0.0, 255.0) as u8;
                    }
                }
            }
            for k in 0..3 {
                e[k] += step_x[k];
            }
        }
    }
}

#[cfg(test)]
mod tests;
