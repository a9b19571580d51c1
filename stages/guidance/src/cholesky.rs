//! Small dense symmetric positive-definite algebra for the mixture's covariances (d ≤ ~16): Cholesky
//! factors, the precision Cholesky factor `U = L⁻ᵀ` (so `Σ⁻¹ = U Uᵀ`, as scikit-learn's
//! `precisions_cholesky_`), and log-determinants. Row-major `d × d` slices; no allocation beyond the
//! returned factor, no panics (a non-positive pivot is `None`).

/// The lower Cholesky factor `L` of the symmetric `d × d` matrix `a` (row-major; only its lower
/// triangle is read), `a = L Lᵀ`; `None` when a pivot is not positive and finite.
pub fn cholesky_lower(a: &[f64], d: usize) -> Option<Vec<f64>> {
    if a.len() != d * d {
        return None;
    }
    let mut l = vec![0.0; d * d];
    for j in 0..d {
        let mut s = a[j * d + j];
        for k in 0..j {
            s -= l[j * d + k] * l[j * d + k];
        }
        if !(s > 0.0 && s.is_finite()) {
            return None;
        }
        let ljj = s.sqrt();
        l[j * d + j] = ljj;
        for i in j + 1..d {
            let mut s = a[i * d + j];
            for k in 0..j {
                s -= l[i * d + k] * l[j * d + k];
            }
            l[i * d + j] = s / ljj;
        }
    }
    Some(l)
}

/// `U = L⁻ᵀ` (upper triangular, row-major) from the lower factor `L`: `Σ⁻¹ = U Uᵀ`, and
/// `(x − μ)ᵀ U` is the whitened residual whose squared norm is the Mahalanobis distance.
pub fn precision_cholesky(l: &[f64], d: usize) -> Vec<f64> {
    // Invert L column by column (forward substitution on the unit vectors), then transpose.
    let mut inv = vec![0.0; d * d];
    for c in 0..d {
        for i in c..d {
            let mut s = if i == c { 1.0 } else { 0.0 };
            for k in c..i {
                s -= l[i * d + k] * inv[k * d + c];
            }
            inv[i * d + c] = s / l[i * d + i];
        }
    }
    let mut u = vec![0.0; d * d];
    for i in 0..d {
        for j in 0..d {
            u[i * d + j] = inv[j * d + i];
        }
    }
    u
}

/// `Σ⁻¹` of a symmetric positive-definite matrix from its lower factor (`Σ⁻¹ = U Uᵀ`).
pub fn inverse_from_lower(l: &[f64], d: usize) -> Vec<f64> {
    let u = precision_cholesky(l, d);
    let mut out = vec![0.0; d * d];
    for i in 0..d {
        for j in 0..d {
            let mut s = 0.0;
            for k in i.max(j)..d {
                s += u[i * d + k] * u[j * d + k];
            }
            out[i * d + j] = s;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn factors_and_inverse_of_a_known_matrix() {
        let a = [4.0, 2.0, 0.6, 2.0, 2.0, 0.5, 0.6, 0.5, 3.0];
        let l = cholesky_lower(&a, 3).expect("positive definite");
        for i in 0..3 {
            for j in 0..3 {
                let s: f64 = (0..3).map(|k| l[i * 3 + k] * l[j * 3 + k]).sum();
                assert!((s - a[i * 3 + j]).abs() < 1e-12);
            }
        }
        let inv = inverse_from_lower(&l, 3);
        for i in 0..3 {
            for j in 0..3 {
                let s: f64 = (0..3).map(|k| a[i * 3 + k] * inv[k * 3 + j]).sum();
                assert!((s - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        let det = 4.0 * (2.0 * 3.0 - 0.25) - 2.0 * (2.0 * 3.0 - 0.5 * 0.6) + 0.6 * (2.0 * 0.5 - 2.0 * 0.6);
        assert!(((0..3).map(|j| l[j * 4].ln()).sum::<f64>() * 2.0 - f64::ln(det)).abs() < 1e-12);
    }

    #[test]
    fn refuses_indefinite_and_nan() {
        assert!(cholesky_lower(&[1.0, 2.0, 2.0, 1.0], 2).is_none());
        assert!(cholesky_lower(&[f64::NAN, 0.0, 0.0, 1.0], 2).is_none());
        assert!(cholesky_lower(&[1.0, 0.0, 0.0], 2).is_none());
    }
}
