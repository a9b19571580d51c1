//! Which tumour, which kidney: connected components of the label map, the tumour mask dilated, and
//! the kidney component with the largest contact.

use surgforge_ct::LabelMap;
use surgforge_mesh::cleanup::mask_components;

use crate::SceneError;
use crate::geometry::{V3, add, scale};
use crate::stage::MultipleTumours;

/// One 6-connected component of a label.
#[derive(Debug, Clone, PartialEq)]
pub struct Component {
    /// Component id in [`Selection::kidney_ids`] / [`Selection::tumour_ids`] (1-based, scan order).
    pub id: u32,
    pub voxels: usize,
    /// Mean world position of its voxel centres, CT world mm.
    pub centroid_mm: V3,
}

/// The outcome of choosing the tumour and the kidney that carries it.
#[derive(Debug, Clone)]
pub struct Selection {
    /// Per voxel: kidney component id (0 = not kidney).
    pub kidney_ids: Vec<u32>,
    /// Per voxel: tumour component id (0 = not tumour).
    pub tumour_ids: Vec<u32>,
    pub kidneys: Vec<Component>,
    pub tumours: Vec<Component>,
    /// The chosen tumour's component id.
    pub tumour: u32,
    /// The chosen kidney's component id.
    pub kidney: u32,
    /// Kidney voxels of the chosen kidney inside the dilated tumour mask.
    pub contact_voxels: usize,
    /// "left" or "right" (patient side; RAS +x is patient right).
    pub side: &'static str,
    /// What the side was decided against: "other kidney" or "grid centre".
    pub side_reference: &'static str,
}

impl Selection {
    pub fn kidney_component(&self) -> &Component {
        &self.kidneys[self.kidney as usize - 1]
    }
    pub fn tumour_component(&self) -> &Component {
        &self.tumours[self.tumour as usize - 1]
    }
}

fn components(labels: &LabelMap, value: u8) -> (Vec<u32>, Vec<Component>) {
    let mask = surgforge_ct::Volume {
        dims: labels.dims,
        affine: labels.affine,
        data: labels.data.iter().map(|&l| (l == value) as u8).collect(),
    };
    let (ids, counts) = mask_components(&mask);
    let mut sums = vec![[0.0f64; 3]; counts.len()];
    let [nx, ny, _] = labels.dims;
    for (n, &id) in ids.iter().enumerate() {
        if id != 0 {
            let ijk = [(n % nx) as f64, ((n / nx) % ny) as f64, (n / (nx * ny)) as f64];
            sums[id as usize] = add(sums[id as usize], ijk);
        }
    }
    let comps = (1..counts.len())
        .map(|id| Component {
            id: id as u32,
            voxels: counts[id],
            centroid_mm: labels.world(scale(sums[id], 1.0 / counts[id] as f64)),
        })
        .collect();
    (ids, comps)
}

/// Kidney voxels per kidney component inside the tumour component `tumour` dilated by `steps`
/// 26-neighbourhood steps. Index = kidney component id.
fn contact_counts(
    labels: &LabelMap,
    kidney_ids: &[u32],
    tumour_ids: &[u32],
    tumour: u32,
    steps: u32,
    n: usize,
) -> Vec<usize> {
    let [nx, ny, nz] = labels.dims;
    let r = steps as usize;
    let mut touched = vec![false; kidney_ids.len()];
    for (p, &t) in tumour_ids.iter().enumerate() {
        if t != tumour {
            continue;
        }
        let (i, j, k) = (p % nx, (p / nx) % ny, p / (nx * ny));
        for kk in k.saturating_sub(r)..=(k + r).min(nz - 1) {
            for jj in j.saturating_sub(r)..=(j + r).min(ny - 1) {
                for ii in i.saturating_sub(r)..=(i + r).min(nx - 1) {
                    touched[ii + nx * (jj + ny * kk)] = true;
                }
            }
        }
    }
    let mut counts = vec![0usize; n + 1];
    for (q, &hit) in touched.iter().enumerate() {
        if hit && kidney_ids[q] != 0 {
            counts[kidney_ids[q] as usize] += 1;
        }
    }
    counts
}

/// Chooses the tumour and the kidney carrying it.
///
/// The kidney label is split into 6-connected components; each tumour component's mask is dilated
/// by `dilation` voxels and the kidney component with the most voxels inside it carries that
/// tumour (ties: the earlier component in scan order). Several tumour components follow `policy`;
/// with [`MultipleTumours::Largest`] the largest component that touches a kidney is chosen.
///
/// The side is "right" when the kidney's voxel centroid has a larger RAS x than the largest other
/// kidney component's, "left" otherwise; with a single kidney component the grid's world centre
/// stands in for the midline.
///
/// Errors: [`SceneError::NoTumour`] (no tumour voxels), [`SceneError::NoKidney`] (no kidney voxels),
/// [`SceneError::TumourTouchesNoKidney`], [`SceneError::MultipleTumours`].
pub fn select(
    labels: &LabelMap,
    kidney_value: u8,
    tumour_value: u8,
    dilation: u32,
    policy: MultipleTumours,
) -> Result<Selection, SceneError> {
    let (tumour_ids, tumours) = components(labels, tumour_value);
    if tumours.is_empty() {
        return Err(SceneError::NoTumour { label: tumour_value });
    }
    let (kidney_ids, kidneys) = components(labels, kidney_value);
    if kidneys.is_empty() {
        return Err(SceneError::NoKidney { label: kidney_value });
    }
    if tumours.len() > 1 && policy == MultipleTumours::Error {
        return Err(SceneError::MultipleTumours {
            count: tumours.len(),
            voxels: tumours.iter().map(|t| t.voxels).collect(),
        });
    }
    // Largest first (ties: scan order), and the first that touches a kidney.
    let mut order: Vec<&Component> = tumours.iter().collect();
    order.sort_by(|a, b| b.voxels.cmp(&a.voxels).then(a.id.cmp(&b.id)));
    let mut chosen = None;
    for t in order {
        let counts = contact_counts(labels, &kidney_ids, &tumour_ids, t.id, dilation.max(1), kidneys.len());
        let best = (1..counts.len()).max_by(|&a, &b| counts[a].cmp(&counts[b]).then(b.cmp(&a)));
        if let Some(k) = best
            && counts[k] > 0
        {
            chosen = Some((t.id, k as u32, counts[k]));
            break;
        }
    }
    let Some((tumour, kidney, contact_voxels)) = chosen else {
        return Err(SceneError::TumourTouchesNoKidney {
            tumour_components: tumours.len(),
            tumour_voxels: tumours.iter().map(|t| t.voxels).sum(),
            dilation_voxels: dilation.max(1),
        });
    };
    let me = &kidneys[kidney as usize - 1];
    let other = kidneys.iter().filter(|k| k.id != kidney).max_by(|a, b| a.voxels.cmp(&b.voxels).then(b.id.cmp(&a.id)));
    let (reference_x, side_reference) = match other {
        Some(o) => (o.centroid_mm[0], "other kidney"),
        None => {
            let d = labels.dims.map(|n| (n as f64 - 1.0) / 2.0);
            (labels.world(d)[0], "grid centre")
        }
    };
    let side = if me.centroid_mm[0] > reference_x { "right" } else { "left" };
    Ok(Selection { kidney_ids, tumour_ids, kidneys, tumours, tumour, kidney, contact_voxels, side, side_reference })
}

#[cfg(test)]
mod tests {
    use super::*;
    use surgforge_ct::volume::IDENTITY;

    fn grid() -> LabelMap {
        LabelMap::filled([20, 10, 10], IDENTITY, 0)
    }
    fn fill(l: &mut LabelMap, lo: [usize; 3], hi: [usize; 3], v: u8) {
        for k in lo[2]..hi[2] {
            for j in lo[1]..hi[1] {
                for i in lo[0]..hi[0] {
                    let n = l.index(i, j, k);
                    l.data[n] = v;
                }
            }
        }
    }

    #[test]
    fn chooses_the_touching_kidney_and_its_side() {
        let mut l = grid();
        fill(&mut l, [1, 2, 2], [6, 8, 8], 1); // low x: patient left in RAS
        fill(&mut l, [12, 2, 2], [18, 8, 8], 1);
        fill(&mut l, [6, 4, 4], [8, 6, 6], 2); // touches the low-x kidney
        let s = select(&l, 1, 2, 1, MultipleTumours::Largest).unwrap();
        assert_eq!(s.kidneys.len(), 2);
        assert_eq!(s.kidney_component().centroid_mm[0], 3.0);
        assert_eq!((s.side, s.side_reference), ("left", "other kidney"));
        assert!(s.contact_voxels > 0);
    }

    #[test]
    fn error_cases() {
        let mut l = grid();
        fill(&mut l, [1, 2, 2], [6, 8, 8], 1);
        assert!(matches!(select(&l, 1, 2, 1, MultipleTumours::Largest), Err(SceneError::NoTumour { label: 2 })));
        fill(&mut l, [14, 4, 4], [16, 6, 6], 2); // far from the kidney
        assert!(matches!(
            select(&l, 1, 2, 1, MultipleTumours::Largest),
            Err(SceneError::TumourTouchesNoKidney { tumour_components: 1, .. })
        ));
        fill(&mut l, [6, 4, 4], [7, 5, 5], 2); // a second, small tumour that touches
        assert!(matches!(
            select(&l, 1, 2, 1, MultipleTumours::Error),
            Err(SceneError::MultipleTumours { count: 2, .. })
        ));
        // "largest": the large one touches nothing, so the small touching one is chosen.
        let s = select(&l, 1, 2, 1, MultipleTumours::Largest).unwrap();
        assert_eq!(s.tumour_component().voxels, 1);
        assert_eq!(s.side_reference, "grid centre");
        let empty = grid();
        let mut only_tumour = empty.clone();
        fill(&mut only_tumour, [6, 4, 4], [7, 5, 5], 2);
        assert!(matches!(select(&only_tumour, 1, 2, 1, MultipleTumours::Largest), Err(SceneError::NoKidney { .. })));
    }
}
