//! The peers' benchmark label volume (`bench/peers/common.py`, `make_ct`), rebuilt in Rust: two
//! rotated kidney ellipsoids (label 1) and a tumour sphere on the image-right kidney (label 2) on a
//! 512 × 512 × 256 grid at 0.8 × 0.8 × 2.5 mm with the RAS affine diag(−0.8, −0.8, 2.5), centred.
//! The geometry is the same arithmetic in the same precision (float32 for the kidneys), so the
//! voxel counts match the peers' (kidney 851,034, tumour 20,863) to within rounding at the rim.

use rayon::prelude::*;
use surgforge_ct::LabelMap;
use surgforge_ct::volume::Affine;

/// Grid size (x, y, z) voxels.
pub const SHAPE: [usize; 3] = [512, 512, 256];
/// Voxel size, mm.
pub const SPACING: [f64; 3] = [0.8, 0.8, 2.5];

fn rot(ax: f64, ay: f64, az: f64) -> [[f64; 3]; 3] {
    let (ax, ay, az) = (ax.to_radians(), ay.to_radians(), az.to_radians());
    let rx = [[1.0, 0.0, 0.0], [0.0, ax.cos(), -ax.sin()], [0.0, ax.sin(), ax.cos()]];
    let ry = [[ay.cos(), 0.0, ay.sin()], [0.0, 1.0, 0.0], [-ay.sin(), 0.0, ay.cos()]];
    let rz = [[az.cos(), -az.sin(), 0.0], [az.sin(), az.cos(), 0.0], [0.0, 0.0, 1.0]];
    let mul = |a: [[f64; 3]; 3], b: [[f64; 3]; 3]| -> [[f64; 3]; 3] {
        std::array::from_fn(|r| std::array::from_fn(|c| (0..3).map(|k| a[r][k] * b[k][c]).sum()))
    };
    mul(mul(rz, ry), rx)
}

/// The peers' RAS affine.
pub fn affine() -> Affine {
    let [sx, sy, sz] = SPACING;
    let [nx, ny, nz] = SHAPE.map(|n| n as f64);
    [
        [-sx, 0.0, 0.0, sx * (nx - 1.0) / 2.0],
        [0.0, -sy, 0.0, sy * (ny - 1.0) / 2.0],
        [0.0, 0.0, sz, -sz * (nz - 1.0) / 2.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

/// The label volume (0 background, 1 kidney, 2 tumour).
pub fn kidney_phantom() -> LabelMap {
    let [nx, ny, nz] = SHAPE;
    let coord = |i: usize, n: usize, s: f64| (i as f32 - (n as f32 - 1.0) / 2.0) * s as f32;
    let semi = [40.0f32, 55.0, 75.0];
    let kidneys = [((-80.0f32, 40.0f32, 10.0f32), rot(8.0, -12.0, 20.0)), ((82.0, 42.0, 25.0), rot(-6.0, 10.0, -18.0))];
    let (kc, kr) = kidneys[1];
    let lat = [kr[0][0] as f32, kr[1][0] as f32, kr[2][0] as f32];
    let tc = [
        kc.0 as f64 + (lat[0] * (semi[0] - 4.0)) as f64,
        kc.1 as f64 + (lat[1] * (semi[0] - 4.0)) as f64,
        kc.2 as f64 + (lat[2] * (semi[0] - 4.0)) as f64,
    ];
    let mut data = vec![0u8; nx * ny * nz];
    data.par_chunks_mut(nx * ny).enumerate().for_each(|(k, slice)| {
        let z = coord(k, nz, SPACING[2]);
        for j in 0..ny {
            let y = coord(j, ny, SPACING[1]);
            for i in 0..nx {
                let x = coord(i, nx, SPACING[0]);
                let mut label = 0u8;
                for &((cx, cy, cz), r) in &kidneys {
                    let r: [[f32; 3]; 3] = r.map(|row| row.map(|v| v as f32));
                    let (dx, dy, dz) = (x - cx, y - cy, z - cz);
                    let u = r[0][0] * dx + r[1][0] * dy + r[2][0] * dz;
                    let v = r[0][1] * dx + r[1][1] * dy + r[2][1] * dz;
                    let w = r[0][2] * dx + r[1][2] * dy + r[2][2] * dz;
                    let rr = ((u / semi[0]).powi(2) + (v / semi[1]).powi(2) + (w / semi[2]).powi(2)).sqrt();
                    if rr <= 1.0 {
                        label = 1;
                    }
                }
                let d = ((x as f64 - tc[0]).powi(2) + (y as f64 - tc[1]).powi(2) + (z as f64 - tc[2]).powi(2)).sqrt();
                if d <= 20.0 {
                    label = 2;
                }
                slice[i + nx * j] = label;
            }
        }
    });
    LabelMap { dims: SHAPE, affine: affine(), data }
}
