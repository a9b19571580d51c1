//! Deterministic abdominal CT phantoms in Hounsfield units, with their KiTS-convention label maps.
//!
//! A body ellipse (fat ring, soft tissue), a spine (cortical shell, cancellous core), two kidneys with
//! cortex / medulla / sinus contrast, a tumour on one kidney's surface (radius, place and side drawn
//! from the seed), optionally a cyst, and Gaussian noise. The same parameters give the same bytes.

use crate::volume::{Affine, Volume};
use serde::{Deserialize, Serialize};

/// What a phantom looks like. Distances in millimetres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhantomParams {
    /// Voxel counts along x, y, z.
    pub shape: [usize; 3],
    /// Voxel size along x, y, z (mm).
    pub spacing: [f64; 3],
    pub seed: u64,
    /// Add a cyst (label 3) to the kidney without the tumour.
    pub cyst: bool,
    /// Standard deviation of the Gaussian noise (HU).
    pub noise_hu: f64,
}

impl Default for PhantomParams {
    fn default() -> Self {
        PhantomParams { shape: [512, 512, 128], spacing: [0.8, 0.8, 2.5], seed: 0, cyst: false, noise_hu: 20.0 }
    }
}

/// Where the phantom's tumour ended up, so tests and users can check what later stages find.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PhantomTruth {
    /// "left" or "right": the patient side of the kidney carrying the tumour.
    pub tumour_side: String,
    pub tumour_radius_mm: f64,
    /// RAS world position of the tumour's centre (mm).
    pub tumour_centre_mm: [f64; 3],
    pub kidney_centres_mm: [[f64; 3]; 2],
}

/// A phantom CT, its labels, and what was placed where.
pub struct Phantom {
    pub ct: Volume<i16>,
    pub labels: Volume<u8>,
    pub truth: PhantomTruth,
}

use surgforge_contract::SplitMix64 as SplitMix;

/// A kidney: an ellipsoid rotated about the S axis, semi-axes in mm.
struct Kidney {
    centre: [f64; 3],
    semi: [f64; 3],
    /// Rotation about S (radians).
    yaw: f64,
}

impl Kidney {
    /// Local coordinates of a world point, in units of the semi-axes (|q| = 1 on the surface).
    fn local(&self, p: [f64; 3]) -> [f64; 3] {
        let d = [p[0] - self.centre[0], p[1] - self.centre[1], p[2] - self.centre[2]];
        let (s, c) = self.yaw.sin_cos();
        let x = c * d[0] + s * d[1];
        let y = -s * d[0] + c * d[1];
        [x / self.semi[0], y / self.semi[1], d[2] / self.semi[2]]
    }
    /// The world point on the surface in local direction `u` (unit vector).
    fn surface(&self, u: [f64; 3]) -> [f64; 3] {
        let l = [u[0] * self.semi[0], u[1] * self.semi[1], u[2] * self.semi[2]];
        let (s, c) = self.yaw.sin_cos();
        [self.centre[0] + c * l[0] - s * l[1], self.centre[1] + s * l[0] + c * l[1], self.centre[2] + l[2]]
    }
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Makes a phantom. The grid is centred on the world origin with an LPS-style affine
/// `diag(-sx, -sy, sz)`, as scanners and KiTS files commonly have, so readers must reorient.
pub fn make_phantom(p: &PhantomParams) -> Phantom {
    let mut rng = SplitMix(p.seed ^ 0x5EED_CAFE_F00D_0001);
    let [nx, ny, nz] = p.shape;
    let [sx, sy, sz] = p.spacing;
    let affine: Affine = [
        [-sx, 0.0, 0.0, sx * (nx as f64 - 1.0) / 2.0],
        [0.0, -sy, 0.0, sy * (ny as f64 - 1.0) / 2.0],
        [0.0, 0.0, sz, -sz * (nz as f64 - 1.0) / 2.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    // Anatomy scaled to the field of view so that small sample grids still hold every organ.
    let half_x = sx * nx as f64 / 2.0;
    let half_z = sz * nz as f64 / 2.0;
    let scale = (half_x / 200.0).min(half_z / 95.0).min(1.0);
    let body = [170.0 * scale, 125.0 * scale];
    let kidneys = [
        Kidney {
            centre: [75.0 * scale, -35.0 * scale, rng.range(-8.0, 8.0) * scale],
            semi: [40.0 * scale, 55.0 * scale, 75.0 * scale],
            yaw: rng.range(0.15, 0.35),
        },
        Kidney {
            centre: [-75.0 * scale, -35.0 * scale, rng.range(-8.0, 8.0) * scale],
            semi: [40.0 * scale, 55.0 * scale, 75.0 * scale],
            yaw: -rng.range(0.15, 0.35),
        },
    ];
    // Tumour: on kidney 0 (patient right, +x in RAS) or 1, on the lateral half of its surface.
    let which = (rng.next_u64() % 2) as usize;
    let radius = rng.range(12.0, 22.0) * scale;
    let lateral = if which == 0 { 1.0 } else { -1.0 };
    let (theta, phi) = (rng.range(-0.6, 0.6), rng.range(-0.5, 0.5));
    let u = [lateral * theta.cos() * phi.cos(), theta.sin() * phi.cos(), phi.sin()];
    let k = &kidneys[which];
    let on_surface = k.surface(u);
    // Push the centre outward along the radial direction so about a third of the tumour protrudes.
    let radial = {
        let d = [on_surface[0] - k.centre[0], on_surface[1] - k.centre[1], on_surface[2] - k.centre[2]];
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        [d[0] / n, d[1] / n, d[2] / n]
    };
    let tumour = [
        on_surface[0] + 0.3 * radius * radial[0],
        on_surface[1] + 0.3 * radius * radial[1],
        on_surface[2] + 0.3 * radius * radial[2],
    ];
    let cyst = p.cyst.then(|| {
        let k = &kidneys[1 - which];
        (k.surface([-lateral * 0.3, 0.2, 0.93]), 8.0 * scale)
    });

    let mut ct = Volume::filled(p.shape, affine, -1000i16);
    let mut labels = Volume::filled(p.shape, affine, 0u8);
    let spine = [0.0, -85.0 * scale];
    for kk in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let w = ct.world([i as f64, j as f64, kk as f64]);
                let noise = p.noise_hu * rng.gaussian();
                let e = (w[0] / body[0]).powi(2) + (w[1] / body[1]).powi(2);
                let (mut hu, mut label) = (-1000.0, 0u8);
                if e <= 1.0 {
                    let depth = (1.0 - e.sqrt()) * body[0];
                    hu = if depth < 15.0 * scale {
                        -100.0
                    } else {
                        40.0 + 15.0 * (w[0] * 0.05).sin() * (w[2] * 0.04).cos()
                    };
                    let rs = ((w[0] - spine[0]).powi(2) + (w[1] - spine[1]).powi(2)).sqrt();
                    if rs < 22.0 * scale {
                        hu = if rs > 18.0 * scale { 1000.0 } else { 700.0 };
                    }
                    for kidney in &kidneys {
                        let q = kidney.local(w);
                        let r = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
                        if r <= 1.0 {
                            label = 1;
                            hu = if r > 0.85 {
                                180.0
                            } else if r > 0.4 {
                                30.0
                            } else {
                                -40.0
                            };
                        }
                    }
                    if dist(w, tumour) <= radius {
                        label = 2;
                        hu = 60.0 + 25.0 * ((w[0] * 0.3).sin() * (w[1] * 0.3).cos() * (w[2] * 0.2).sin());
                    }
                    if let Some((c, r)) = cyst
                        && dist(w, c) <= r
                    {
                        label = 3;
                        hu = 5.0;
                    }
                }
                let n = ct.index(i, j, kk);
                ct.data[n] = (hu + noise).round().clamp(-1024.0, 3071.0) as i16;
                labels.data[n] = label;
            }
        }
    }
    // Patient right is RAS +x: kidney 0.
    let truth = PhantomTruth {
        tumour_side: if which == 0 { "right" } else { "left" }.to_string(),
        tumour_radius_mm: radius,
        tumour_centre_mm: tumour,
        kidney_centres_mm: [kidneys[0].centre, kidneys[1].centre],
    };
    Phantom { ct, labels, truth }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small(seed: u64) -> PhantomParams {
        PhantomParams { shape: [64, 48, 24], spacing: [5.6, 5.6, 8.0], seed, cyst: true, noise_hu: 20.0 }
    }

    #[test]
    fn same_seed_same_voxels_other_seed_other_tumour() {
        let a = make_phantom(&small(1));
        let b = make_phantom(&small(1));
        assert_eq!(a.ct.data, b.ct.data);
        assert_eq!(a.labels.data, b.labels.data);
        let c = make_phantom(&small(2));
        assert_ne!(a.truth.tumour_centre_mm, c.truth.tumour_centre_mm);
    }

    #[test]
    fn every_organ_is_present_and_tumour_touches_its_kidney() {
        for seed in 0..6 {
            let ph = make_phantom(&small(seed));
            let count = |l: u8| ph.labels.data.iter().filter(|&&x| x == l).count();
            assert!(count(1) > 500, "kidney voxels {}", count(1));
            assert!(count(2) > 20, "tumour voxels {}", count(2));
            assert!(count(3) > 0, "cyst voxels");
            // The tumour's centre lies on the side its truth names (RAS: right is +x).
            let x = ph.truth.tumour_centre_mm[0];
            assert_eq!(ph.truth.tumour_side == "right", x > 0.0);
        }
    }
}
