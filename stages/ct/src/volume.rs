//! `Volume<T>`: a 3D grid of voxels with the affine that places it in the world.

/// A 4×4 affine, row-major: `world = A · [i, j, k, 1]ᵀ`, world in millimetres (RAS+ for NIfTI).
pub type Affine = [[f64; 4]; 4];

/// The identity affine.
pub const IDENTITY: Affine = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];

/// A 3D voxel grid. Voxels are stored with `i` fastest, then `j`, then `k` (NIfTI's order):
/// the voxel `(i, j, k)` is `data[i + dims[0] * (j + dims[1] * k)]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Volume<T> {
    /// Voxel counts along i, j, k.
    pub dims: [usize; 3],
    /// Voxel index → world millimetres.
    pub affine: Affine,
    pub data: Vec<T>,
}

/// A CT in Hounsfield units.
pub type CtVolume = Volume<i16>;

/// A label map on a CT's grid: 0 background, then the manifest's labels (KiTS: 1 kidney, 2 tumour, 3 cyst).
pub type LabelMap = Volume<u8>;

impl<T: Copy> Volume<T> {
    /// A volume filled with `value`.
    pub fn filled(dims: [usize; 3], affine: Affine, value: T) -> Self {
        Volume { dims, affine, data: vec![value; dims[0] * dims[1] * dims[2]] }
    }

    /// The number of voxels.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// The linear index of voxel `(i, j, k)`.
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    #[inline]
    pub fn get(&self, i: usize, j: usize, k: usize) -> T {
        self.data[self.index(i, j, k)]
    }

    /// Voxel sizes in millimetres: the lengths of the affine's first three columns.
    pub fn spacing(&self) -> [f64; 3] {
        spacing_of(&self.affine)
    }

    /// The world position (mm) of the centre of voxel `(i, j, k)`; fractional indices allowed.
    pub fn world(&self, ijk: [f64; 3]) -> [f64; 3] {
        apply(&self.affine, ijk)
    }

    /// The volume of one voxel in mm³ (absolute determinant of the affine's 3×3 part).
    pub fn voxel_volume_mm3(&self) -> f64 {
        det3(&self.affine).abs()
    }

    /// Whether `other` lies on exactly the same grid (dims equal, affines equal within `tol` mm).
    pub fn same_grid<U>(&self, other: &Volume<U>, tol: f64) -> bool {
        self.dims == other.dims
            && self.affine.iter().flatten().zip(other.affine.iter().flatten()).all(|(a, b)| (a - b).abs() <= tol)
    }
}

/// The lengths of an affine's first three columns (voxel sizes, mm).
pub fn spacing_of(a: &Affine) -> [f64; 3] {
    let mut s = [0.0; 3];
    for (c, out) in s.iter_mut().enumerate() {
        *out = (a[0][c] * a[0][c] + a[1][c] * a[1][c] + a[2][c] * a[2][c]).sqrt();
    }
    s
}

/// `A · [p, 1]`, the first three components.
pub fn apply(a: &Affine, p: [f64; 3]) -> [f64; 3] {
    let mut w = [0.0; 3];
    for (r, out) in w.iter_mut().enumerate() {
        *out = a[r][0] * p[0] + a[r][1] * p[1] + a[r][2] * p[2] + a[r][3];
    }
    w
}

/// The determinant of the affine's 3×3 part.
pub fn det3(a: &Affine) -> f64 {
    a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
}

/// The product `a · b` of two affines.
pub fn matmul(a: &Affine, b: &Affine) -> Affine {
    let mut m = [[0.0; 4]; 4];
    for (r, row) in m.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[r][k] * b[k][c]).sum();
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_is_i_fastest() {
        let v = Volume::filled([3, 4, 5], IDENTITY, 0u8);
        assert_eq!(v.index(1, 0, 0), 1);
        assert_eq!(v.index(0, 1, 0), 3);
        assert_eq!(v.index(0, 0, 1), 12);
        assert_eq!(v.len(), 60);
    }

    #[test]
    fn spacing_and_voxel_volume_follow_the_affine() {
        let mut a = IDENTITY;
        a[0][0] = -0.8;
        a[1][1] = -0.8;
        a[2][2] = 2.5;
        let v = Volume::filled([2, 2, 2], a, 0i16);
        assert_eq!(v.spacing(), [0.8, 0.8, 2.5]);
        assert!((v.voxel_volume_mm3() - 1.6).abs() < 1e-12);
        assert_eq!(v.world([1.0, 1.0, 1.0]), [-0.8, -0.8, 2.5]);
    }
}
