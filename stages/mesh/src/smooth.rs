//! Surface smoothing: Taubin's λ|μ filter and the windowed-sinc filter (Taubin, Zhang and Golub,
//! "Optimal surface smoothing as filter design", IBM RC-20404, 1996) as VTK's
//! vtkWindowedSincPolyDataFilter implements it: Chebyshev polynomial of the umbrella operator,
//! Hamming-windowed sinc coefficients, the Newton-Raphson pass-band offset, optional coordinate
//! normalisation. Both move vertices only; topology is untouched. Every vertex update reads the
//! previous iterate only, so parallel execution gives the same bytes as serial.

use rayon::prelude::*;

use crate::mesh::Mesh;

/// Vertex neighbours in compressed rows: the neighbours of v are `adj[start[v]..start[v + 1]]`,
/// ascending and distinct.
pub struct Neighbours {
    start: Vec<u32>,
    adj: Vec<u32>,
}

impl Neighbours {
    /// Neighbours through triangle edges.
    pub fn of(mesh: &Mesh) -> Self {
        let nv = mesh.vertices.len();
        let mut count = vec![0u32; nv + 1];
        for t in &mesh.triangles {
            for &v in t {
                count[v as usize + 1] += 2;
            }
        }
        for v in 0..nv {
            count[v + 1] += count[v];
        }
        let mut fill = count.clone();
        let mut raw = vec![0u32; count[nv] as usize];
        for t in &mesh.triangles {
            for c in 0..3 {
                let v = t[c] as usize;
                raw[fill[v] as usize] = t[(c + 1) % 3];
                raw[fill[v] as usize + 1] = t[(c + 2) % 3];
                fill[v] += 2;
            }
        }
        // Sort and dedup each row, then compact.
        let mut start = Vec::with_capacity(nv + 1);
        let mut adj = Vec::with_capacity(raw.len() / 2);
        start.push(0u32);
        for v in 0..nv {
            let row = &mut raw[count[v] as usize..count[v + 1] as usize];
            row.sort_unstable();
            let mut last = u32::MAX;
            for &w in row.iter() {
                if w != last {
                    adj.push(w);
                    last = w;
                }
            }
            start.push(adj.len() as u32);
        }
        Neighbours { start, adj }
    }

    #[inline]
    pub fn of_vertex(&self, v: usize) -> &[u32] {
        &self.adj[self.start[v] as usize..self.start[v + 1] as usize]
    }
}

/// `out[v] = x[v] + factor · (mean of x over v's neighbours − x[v])`.
fn umbrella_step(nb: &Neighbours, x: &[[f64; 3]], factor: f64, out: &mut [[f64; 3]]) {
    out.par_iter_mut().enumerate().for_each(|(v, o)| {
        let n = nb.of_vertex(v);
        let p = x[v];
        if n.is_empty() {
            *o = p;
            return;
        }
        let mut s = [0.0; 3];
        for &w in n {
            let q = x[w as usize];
            s[0] += q[0];
            s[1] += q[1];
            s[2] += q[2];
        }
        let inv = 1.0 / n.len() as f64;
        *o = std::array::from_fn(|c| p[c] + factor * (s[c] * inv - p[c]));
    });
}

/// Taubin smoothing: per iteration a shrinking step λ > 0 and an inflating step μ < −λ of the
/// uniform umbrella operator. Returns the relative volume change.
pub fn taubin(mesh: &mut Mesh, lambda: f64, mu: f64, iterations: u32) -> f64 {
    let v0 = mesh.signed_volume_mm3();
    let nb = Neighbours::of(mesh);
    let mut tmp = mesh.vertices.clone();
    for _ in 0..iterations {
        umbrella_step(&nb, &mesh.vertices, lambda, &mut tmp);
        umbrella_step(&nb, &tmp, mu, &mut mesh.vertices);
    }
    relative_change(v0, mesh.signed_volume_mm3())
}

fn relative_change(before: f64, after: f64) -> f64 {
    if before != 0.0 { (after - before) / before } else { 0.0 }
}

/// The Chebyshev coefficients c₀..c_N of the Hamming-windowed sinc low-pass filter with pass band
/// `pass_band` (in [0, 2], VTK's k_PB), offset by Newton-Raphson so that f(k_PB) ≈ 1, as VTK does.
pub fn windowed_sinc_coefficients(iterations: u32, pass_band: f64) -> Vec<f64> {
    let n = iterations as usize;
    let k_pb = pass_band;
    let theta_pb = (1.0 - 0.5 * k_pb).acos();
    let pi = std::f64::consts::PI;
    let w: Vec<f64> = (0..=n).map(|i| 0.54 + 0.46 * (i as f64 * pi / (n as f64 + 1.0)).cos()).collect();
    let mut c = vec![0.0; n + 1];
    let mut cprime = vec![0.0; n + 1];
    let mut sigma = 0.0;
    for _ in 0..500 {
        c[0] = w[0] * (theta_pb + sigma) / pi;
        for i in 1..=n {
            c[i] = 2.0 * w[i] * (i as f64 * (theta_pb + sigma)).sin() / (i as f64 * pi);
        }
        if n < 2 {
            // Order 1: no Newton-Raphson possible (VTK: "object will most likely shrink").
            break;
        }
        cprime[n] = 0.0;
        cprime[n - 1] = 0.0;
        cprime[n - 2] = 2.0 * (n as f64 - 1.0) * c[n - 1];
        for i in (0..n.saturating_sub(2)).rev() {
            cprime[i] = cprime[i + 2] + 2.0 * (i as f64 + 1.0) * c[i + 1];
        }
        let mut f = c[0];
        let mut fp = cprime[0];
        for i in 1..=n {
            let t = (i as f64 * (1.0 - 0.5 * k_pb).acos()).cos();
            f += c[i] * t;
            fp += cprime[i] * t;
        }
        if (f - 1.0).abs() < 1e-3 {
            break;
        }
        sigma -= (f - 1.0) / fp;
    }
    c
}

/// Windowed-sinc smoothing with `iterations` (the filter's polynomial degree, ≥ 1) and `pass_band`
/// (VTK's PassBand: 0.1 default, 0.01 3D Slicer's default; smaller is smoother). With
/// `normalize_coordinates` the vertices are centred on their bounding box and scaled by its
/// diagonal first, then mapped back, as VTK's NormalizeCoordinates does. Every vertex of a closed
/// manifold is "simple" in VTK's terms, so all move. Returns the relative volume change.
pub fn windowed_sinc(mesh: &mut Mesh, iterations: u32, pass_band: f64, normalize_coordinates: bool) -> f64 {
    let v0 = mesh.signed_volume_mm3();
    if iterations == 0 || mesh.vertices.is_empty() {
        return 0.0;
    }
    let c = windowed_sinc_coefficients(iterations, pass_band);
    let nb = Neighbours::of(mesh);
    let (centre, length) = match (normalize_coordinates, mesh.bounds()) {
        (true, Some((lo, hi))) => {
            let d = ((hi[0] - lo[0]).powi(2) + (hi[1] - lo[1]).powi(2) + (hi[2] - lo[2]).powi(2)).sqrt();
            (std::array::from_fn(|a| 0.5 * (lo[a] + hi[a])), if d > 0.0 { d } else { 1.0 })
        }
        _ => ([0.0; 3], 1.0),
    };
    let mut x0: Vec<[f64; 3]> =
        mesh.vertices.iter().map(|p| std::array::from_fn(|a| (p[a] - centre[a]) / length)).collect();
    // x1 = x0 − ½ K x0 = x0 + ½ (mean − x0); x3 = c0 x0 + c1 x1.
    let mut x1 = x0.clone();
    umbrella_step(&nb, &x0, 0.5, &mut x1);
    let mut x3: Vec<[f64; 3]> =
        x0.par_iter().zip(&x1).map(|(a, b)| std::array::from_fn(|k| c[0] * a[k] + c[1] * b[k])).collect();
    let mut x2 = vec![[0.0; 3]; x0.len()];
    for &ci in c.iter().skip(2) {
        // x2 = 2 x1 − x0 − K x1 = x1 − x0 + mean(x1); x3 += c_i x2.
        x2.par_iter_mut().zip(x3.par_iter_mut()).enumerate().for_each(|(v, (o, acc))| {
            let n = nb.of_vertex(v);
            let p1 = x1[v];
            let p0 = x0[v];
            let mut s = [0.0; 3];
            for &w in n {
                let q = x1[w as usize];
                s[0] += q[0];
                s[1] += q[1];
                s[2] += q[2];
            }
            let inv = if n.is_empty() { 0.0 } else { 1.0 / n.len() as f64 };
            let mean = if n.is_empty() { p1 } else { s.map(|x| x * inv) };
            let next: [f64; 3] = std::array::from_fn(|k| p1[k] - p0[k] + mean[k]);
            *o = next;
            for k in 0..3 {
                acc[k] += ci * next[k];
            }
        });
        // Rotate: x0 ← x1, x1 ← x2.
        std::mem::swap(&mut x0, &mut x1);
        std::mem::swap(&mut x1, &mut x2);
    }
    for (p, q) in mesh.vertices.iter_mut().zip(&x3) {
        *p = std::array::from_fn(|a| q[a] * length + centre[a]);
    }
    relative_change(v0, mesh.signed_volume_mm3())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::marching_cubes::marching_cubes;
    use surgforge_ct::Volume;
    use surgforge_ct::volume::IDENTITY;

    fn ball(r: f64) -> Mesh {
        let n = (2.0 * r) as usize + 5;
        let c = (n as f64 - 1.0) / 2.0;
        let mut m = Volume::filled([n, n, n], IDENTITY, 0u8);
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let d = ((i as f64 - c).powi(2) + (j as f64 - c).powi(2) + (k as f64 - c).powi(2)).sqrt();
                    let idx = m.index(i, j, k);
                    m.data[idx] = (d <= r) as u8;
                }
            }
        }
        marching_cubes(&m, 0.0)
    }

    #[test]
    fn coefficients_hit_the_pass_band() {
        let c = windowed_sinc_coefficients(20, 0.1);
        let t = (1.0f64 - 0.05).acos();
        let f: f64 = c.iter().enumerate().map(|(i, ci)| ci * (i as f64 * t).cos()).sum();
        assert!((f - 1.0).abs() < 1e-3, "{f}");
        // Low-pass: the constant component passes unchanged only up to the offset.
        let dc: f64 = c.iter().sum();
        assert!((dc - 1.0).abs() < 0.05, "{dc}");
    }

    #[test]
    fn smoothing_keeps_a_ball_round_and_its_volume() {
        let raw = ball(8.0);
        let v = raw.signed_volume_mm3();
        let spread = |m: &Mesh| {
            let r: Vec<f64> = m
                .vertices
                .iter()
                .map(|p| {
                    let c = 10.0;
                    ((p[0] - c).powi(2) + (p[1] - c).powi(2) + (p[2] - c).powi(2)).sqrt()
                })
                .collect();
            let mean = r.iter().sum::<f64>() / r.len() as f64;
            (r.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / r.len() as f64).sqrt()
        };
        let mut a = raw.clone();
        let dv = windowed_sinc(&mut a, 20, 0.1, true);
        assert!(dv.abs() < 0.02, "{dv}");
        assert!((a.signed_volume_mm3() / v - 1.0 - dv).abs() < 1e-12);
        assert!(spread(&a) < 0.5 * spread(&raw));
        let mut b = raw.clone();
        let dv = taubin(&mut b, 0.5, -0.53, 10);
        assert!(dv.abs() < 0.02, "{dv}");
        assert!(spread(&b) < 0.7 * spread(&raw));
        // Without normalisation the filter's DC gain (Σcᵢ ≠ 1 exactly) scales about the world
        // origin instead of the mesh centre: close, not equal.
        let mut c = raw.clone();
        windowed_sinc(&mut c, 20, 0.1, false);
        for (p, q) in a.vertices.iter().zip(&c.vertices) {
            assert!((p[0] - q[0]).abs() < 0.1);
        }
    }
}
