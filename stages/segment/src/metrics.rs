//! Overlap and surface-distance metrics of a predicted label against a reference.

use surgforge_ct::Volume;

/// Dice of `label` between two maps on the same grid: 2|A∩B| / (|A| + |B|); 1 when both are empty.
pub fn dice(pred: &Volume<u8>, truth: &Volume<u8>, label: u8) -> f64 {
    let (mut both, mut a, mut b) = (0usize, 0usize, 0usize);
    for (&p, &t) in pred.data.iter().zip(&truth.data) {
        let (x, y) = (p == label, t == label);
        a += x as usize;
        b += y as usize;
        both += (x && y) as usize;
    }
    if a + b == 0 { 1.0 } else { 2.0 * both as f64 / (a + b) as f64 }
}

/// The 95th-percentile symmetric Hausdorff distance of `label`, in millimetres (medpy's `hd95`: the
/// 95th percentile of the distances from each surface voxel of one map to the other map's surface,
/// both directions pooled). `None` when either map lacks the label.
pub fn hd95(pred: &Volume<u8>, truth: &Volume<u8>, label: u8) -> Option<f64> {
    let spacing = pred.spacing();
    let dims = pred.dims;
    let a: Vec<bool> = pred.data.iter().map(|&v| v == label).collect();
    let b: Vec<bool> = truth.data.iter().map(|&v| v == label).collect();
    // Work inside the bounding box of both masks (grown by one): distances between points in a box
    // are realised inside it, so the transform is exact there.
    let mut lo = [usize::MAX; 3];
    let mut hi = [0usize; 3];
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let n = i + dims[0] * (j + dims[1] * k);
                if a[n] || b[n] {
                    lo = [lo[0].min(i), lo[1].min(j), lo[2].min(k)];
                    hi = [hi[0].max(i + 1), hi[1].max(j + 1), hi[2].max(k + 1)];
                }
            }
        }
    }
    if !a.contains(&true) || !b.contains(&true) {
        return None;
    }
    for ax in 0..3 {
        lo[ax] = lo[ax].saturating_sub(1);
        hi[ax] = (hi[ax] + 1).min(dims[ax]);
    }
    let bd = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let sub = |m: &[bool]| -> Vec<bool> {
        let mut out = Vec::with_capacity(bd[0] * bd[1] * bd[2]);
        for k in lo[2]..hi[2] {
            for j in lo[1]..hi[1] {
                for i in lo[0]..hi[0] {
                    out.push(m[i + dims[0] * (j + dims[1] * k)]);
                }
            }
        }
        out
    };
    let (sa, sb) = (surface(&sub(&a), bd), surface(&sub(&b), bd));
    let (da, db) = (edt_squared(&sa, bd, spacing), edt_squared(&sb, bd, spacing));
    let mut d: Vec<f64> = Vec::new();
    d.extend(sa.iter().zip(&db).filter(|(s, _)| **s).map(|(_, &x)| x.sqrt()));
    d.extend(sb.iter().zip(&da).filter(|(s, _)| **s).map(|(_, &x)| x.sqrt()));
    d.sort_unstable_by(f64::total_cmp);
    // numpy's default linear percentile.
    let pos = 0.95 * (d.len() - 1) as f64;
    let (f, c) = (pos.floor() as usize, pos.ceil() as usize);
    Some(d[f] + (d[c] - d[f]) * (pos - f as f64))
}

/// Mask voxels with a 6-neighbour outside the mask (or on the grid's border).
fn surface(m: &[bool], dims: [usize; 3]) -> Vec<bool> {
    let [nx, ny, nz] = dims;
    let mut s = vec![false; m.len()];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let n = i + nx * (j + ny * k);
                if !m[n] {
                    continue;
                }
                let edge = i == 0 || j == 0 || k == 0 || i + 1 == nx || j + 1 == ny || k + 1 == nz;
                s[n] = edge || !m[n - 1] || !m[n + 1] || !m[n - nx] || !m[n + nx] || !m[n - nx * ny] || !m[n + nx * ny];
            }
        }
    }
    s
}

/// Exact squared Euclidean distance (mm²) from every voxel to the nearest `feature` voxel, by
/// Felzenszwalb and Huttenlocher's separable lower-envelope transform with anisotropic spacing.
pub fn edt_squared(feature: &[bool], dims: [usize; 3], spacing: [f64; 3]) -> Vec<f64> {
    let mut f: Vec<f64> = feature.iter().map(|&x| if x { 0.0 } else { f64::INFINITY }).collect();
    let strides = [1, dims[0], dims[0] * dims[1]];
    for axis in 0..3 {
        let n = dims[axis];
        let s2 = spacing[axis] * spacing[axis];
        let mut line = vec![0.0; n];
        let mut out = vec![0.0; n];
        let others: Vec<usize> = (0..3).filter(|&a| a != axis).collect();
        for u in 0..dims[others[0]] {
            for v in 0..dims[others[1]] {
                let base = u * strides[others[0]] + v * strides[others[1]];
                for (x, l) in line.iter_mut().enumerate() {
                    *l = f[base + x * strides[axis]];
                }
                edt_1d(&line, s2, &mut out);
                for (x, o) in out.iter().enumerate() {
                    f[base + x * strides[axis]] = *o;
                }
            }
        }
    }
    f
}

/// d(x) = min_q f(q) + s2·(x - q)², `f` may hold infinities.
fn edt_1d(f: &[f64], s2: f64, d: &mut [f64]) {
    let n = f.len();
    let mut v = vec![0usize; n];
    let mut z = vec![0.0f64; n + 1];
    let mut k = 0usize;
    let mut first = None;
    for (q, &fq) in f.iter().enumerate() {
        if fq.is_finite() {
            first = Some(q);
            break;
        }
    }
    let Some(q0) = first else {
        d.iter_mut().for_each(|x| *x = f64::INFINITY);
        return;
    };
    v[0] = q0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in q0 + 1..n {
        if !f[q].is_finite() {
            continue;
        }
        let mut s;
        loop {
            let p = v[k];
            s = ((f[q] + s2 * (q * q) as f64) - (f[p] + s2 * (p * p) as f64)) / (2.0 * s2 * (q as f64 - p as f64));
            // z[0] is -inf, so this stops at k = 0 at the latest.
            if s <= z[k] {
                k -= 1;
            } else {
                break;
            }
        }
        k += 1;
        v[k] = q;
        z[k] = s;
        z[k + 1] = f64::INFINITY;
    }
    let mut k = 0;
    for (x, out) in d.iter_mut().enumerate() {
        while z[k + 1] < x as f64 {
            k += 1;
        }
        let p = v[k];
        *out = s2 * (x as f64 - p as f64).powi(2) + f[p];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use surgforge_ct::volume::IDENTITY;

    fn ball(dims: [usize; 3], c: [f64; 3], r: f64) -> Volume<u8> {
        let mut v = Volume::filled(dims, IDENTITY, 0u8);
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let d = (i as f64 - c[0]).powi(2) + (j as f64 - c[1]).powi(2) + (k as f64 - c[2]).powi(2);
                    if d <= r * r {
                        let n = v.index(i, j, k);
                        v.data[n] = 1;
                    }
                }
            }
        }
        v
    }

    #[test]
    fn dice_of_identical_disjoint_and_empty() {
        let a = ball([20, 20, 20], [10.0; 3], 5.0);
        assert_eq!(dice(&a, &a, 1), 1.0);
        let b = ball([20, 20, 20], [3.0; 3], 1.0);
        let c = ball([20, 20, 20], [16.0; 3], 1.0);
        assert_eq!(dice(&b, &c, 1), 0.0);
        assert_eq!(dice(&b, &c, 2), 1.0);
    }

    #[test]
    fn hd95_of_shifted_balls_is_the_shift() {
        let a = ball([30, 30, 30], [12.0, 15.0, 15.0], 6.0);
        let b = ball([30, 30, 30], [15.0, 15.0, 15.0], 6.0);
        assert_eq!(hd95(&a, &a, 1), Some(0.0));
        let h = hd95(&a, &b, 1).unwrap();
        assert!((2.0..=3.0).contains(&h), "{h}");
        assert_eq!(hd95(&a, &b, 2), None);
    }

    #[test]
    fn edt_matches_brute_force_with_anisotropic_spacing() {
        let dims = [7, 5, 4];
        let spacing = [0.7, 1.3, 2.5];
        let mut feature = vec![false; 140];
        for n in [3usize, 50, 77, 139] {
            feature[n] = true;
        }
        let d = edt_squared(&feature, dims, spacing);
        for (n, &dn) in d.iter().enumerate() {
            let p = [n % 7, (n / 7) % 5, n / 35];
            let brute = feature
                .iter()
                .enumerate()
                .filter(|(_, f)| **f)
                .map(|(m, _)| {
                    let q = [m % 7, (m / 7) % 5, m / 35];
                    (0..3).map(|a| ((p[a] as f64 - q[a] as f64) * spacing[a]).powi(2)).sum::<f64>()
                })
                .fold(f64::INFINITY, f64::min);
            assert!((dn - brute).abs() < 1e-9, "voxel {n}: {dn} vs {brute}");
        }
    }
}
