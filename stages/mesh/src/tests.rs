//! End-to-end tests of [`mesh_organ`] on analytic masks, and property tests on random masks.

use proptest::prelude::*;
use surgforge_ct::volume::IDENTITY;

use super::*;
use crate::cleanup::topology;

/// A label map on a grid with `spacing` (mm) and optional axis flips, with label 1 where
/// `inside(world mm relative to the grid centre)`.
fn analytic(dims: [usize; 3], spacing: [f64; 3], flip: [bool; 3], inside: impl Fn([f64; 3]) -> bool) -> LabelMap {
    let mut affine = IDENTITY;
    for a in 0..3 {
        let s = if flip[a] { -spacing[a] } else { spacing[a] };
        affine[a][a] = s;
        affine[a][3] = -s * (dims[a] as f64 - 1.0) / 2.0 + 3.0 * a as f64;
    }
    let mut v = Volume::filled(dims, affine, 0u8);
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let w = v.world([i as f64, j as f64, k as f64]);
                let p = [w[0], w[1] - 3.0, w[2] - 6.0];
                let idx = v.index(i, j, k);
                v.data[idx] = inside(p) as u8;
            }
        }
    }
    v
}

const SPACING: [f64; 3] = [0.8, 1.0, 1.25];

fn sphere(r: f64, flip: [bool; 3]) -> LabelMap {
    analytic([40, 32, 26], SPACING, flip, |p| p[0] * p[0] + p[1] * p[1] + p[2] * p[2] <= r * r)
}

fn torus(big: f64, small: f64) -> LabelMap {
    analytic([56, 48, 20], SPACING, [false; 3], |p| {
        let q = (p[0] * p[0] + p[1] * p[1]).sqrt() - big;
        q * q + p[2] * p[2] <= small * small
    })
}

fn raw_params() -> MeshParams {
    MeshParams { smoothing: SmoothingMethod::None, decimate_ratio: 1.0, ..MeshParams::default() }
}

fn voxel_volume_ml(labels: &LabelMap) -> f64 {
    labels.data.iter().filter(|&&v| v == 1).count() as f64 * labels.voxel_volume_mm3() / 1000.0
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

#[test]
fn sphere_is_a_closed_genus_zero_surface_with_the_right_volume() {
    let r = 12.0;
    let labels = sphere(r, [false; 3]);
    let analytic_ml = 4.0 / 3.0 * std::f64::consts::PI * r * r * r / 1000.0;
    let raw = mesh_organ(&labels, 1, &raw_params()).expect("a sphere mesh");
    let qa = &raw.report.qa;
    assert!(qa.watertight && qa.manifold, "{qa:?}");
    assert_eq!((qa.genus, qa.components), (0, 1));
    assert!(rel(qa.mask_volume_ml, voxel_volume_ml(&labels)) < 1e-12);
    assert!(rel(qa.volume_ml, analytic_ml) < 0.01, "raw {} vs analytic {analytic_ml}", qa.volume_ml);
    assert!(rel(qa.volume_ml, qa.mask_volume_ml) < 0.01, "raw {} vs voxels {}", qa.volume_ml, qa.mask_volume_ml);
    assert_eq!(qa.hausdorff_mm, 0.0);

    let full = mesh_organ(&labels, 1, &MeshParams::default()).expect("a smoothed, decimated sphere");
    let qa = &full.report.qa;
    assert!(qa.watertight && qa.manifold && qa.genus == 0, "{qa:?}");
    assert!(rel(qa.volume_ml, analytic_ml) < 0.02, "final {} vs analytic {analytic_ml}", qa.volume_ml);
    assert!(full.mesh.triangles.len() as f64 <= 0.1 * raw.mesh.triangles.len() as f64 + 2.0);
    assert!(qa.mean_distance_mm < 0.5 && qa.hausdorff_mm < 1.5, "{qa:?}");
    assert!(qa.min_radius_ratio > 0.0);
}

#[test]
fn torus_has_genus_one_and_the_right_volume() {
    let (big, small) = (14.0, 6.0);
    let labels = torus(big, small);
    let analytic_ml = 2.0 * std::f64::consts::PI.powi(2) * big * small * small / 1000.0;
    for (params, tol) in [(raw_params(), 0.01), (MeshParams::default(), 0.02)] {
        let m = mesh_organ(&labels, 1, &params).expect("a torus mesh");
        let qa = &m.report.qa;
        assert!(qa.watertight && qa.manifold, "{qa:?}");
        assert_eq!((qa.genus, qa.euler_characteristic), (1, 0));
        assert!(rel(qa.volume_ml, analytic_ml) < tol, "{} vs {analytic_ml}", qa.volume_ml);
        assert!(rel(qa.volume_ml, voxel_volume_ml(&labels)) < tol, "{} vs voxels", qa.volume_ml);
    }
    let taubin = MeshParams { smoothing: SmoothingMethod::Taubin, smoothing_iterations: 10, ..MeshParams::default() };
    let m = mesh_organ(&labels, 1, &taubin).expect("a Taubin torus");
    assert!(m.report.qa.watertight && m.report.qa.genus == 1);
    assert!(rel(m.report.qa.volume_ml, analytic_ml) < 0.02);
}

#[test]
fn negative_determinant_keeps_outward_winding() {
    let a = mesh_organ(&sphere(9.0, [false; 3]), 1, &raw_params()).expect("mesh");
    let b = mesh_organ(&sphere(9.0, [true, true, false]), 1, &raw_params()).expect("mesh");
    let c = mesh_organ(&sphere(9.0, [true, false, false]), 1, &raw_params()).expect("mesh");
    for m in [&a, &b, &c] {
        assert!(m.report.qa.volume_ml > 0.0 && m.report.qa.watertight);
    }
    assert!(rel(a.report.qa.volume_ml, c.report.qa.volume_ml) < 1e-9);
    // Normals point away from the centre (0, 3, 6).
    for (p, n) in c.mesh.vertices.iter().zip(&c.normals) {
        let d = [p[0], p[1] - 3.0, p[2] - 6.0];
        assert!(d[0] * n[0] as f64 + d[1] * n[1] as f64 + d[2] * n[2] as f64 > 0.0);
    }
}

#[test]
fn output_is_deterministic_and_independent_of_threads() {
    let labels = torus(14.0, 6.0);
    let params = MeshParams { gaussian_sigma_mm: 0.8, ..MeshParams::default() };
    let a = mesh_organ(&labels, 1, &params).expect("mesh");
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("a pool");
    let b = pool.install(|| mesh_organ(&labels, 1, &params)).expect("mesh");
    assert_eq!(a.mesh, b.mesh);
    assert_eq!(a.report.qa, b.report.qa);
    for f in MeshFormat::ALL {
        assert_eq!(export::encode(&a.mesh, Some(&a.normals), f), export::encode(&b.mesh, Some(&b.normals), f));
    }
    assert!(a.report.qa.watertight && a.report.qa.genus == 1);
}

#[test]
fn diagonal_contacts_mesh_as_separate_closed_sheets() {
    // Two boxes touching along an edge, and two touching at a corner.
    let mut labels = Volume::filled([16, 16, 16], IDENTITY, 0u8);
    for k in 2..14 {
        for j in 2..14 {
            for i in 2..14 {
                let a = i < 8 && j < 8 && k < 8;
                let b = i >= 8 && j >= 8 && k < 8;
                let c = i >= 8 && j >= 8 && k >= 8 && !(i < 10 && j < 10);
                let d = i < 6 && j < 6 && (8..12).contains(&k);
                let idx = labels.index(i, j, k);
                labels.data[idx] = (a || b || c || d) as u8;
            }
        }
    }
    let params = MeshParams { min_component_ml: 0.0, ..raw_params() };
    let m = mesh_organ(&labels, 1, &params).expect("mesh");
    let qa = &m.report.qa;
    assert!(qa.watertight && qa.manifold, "{qa:?}");
    assert_eq!(qa.components, m.report.components_kept);
    let smooth = mesh_organ(&labels, 1, &MeshParams { min_component_ml: 0.0, ..MeshParams::default() }).expect("mesh");
    assert!(smooth.report.qa.watertight && smooth.report.qa.manifold);
}

#[test]
fn components_are_filtered_and_meshed_separately() {
    let mut labels = sphere(8.0, [false; 3]);
    labels.data[0] = 1; // a one-voxel speck in the corner
    let m = mesh_organ(&labels, 1, &MeshParams::default()).expect("mesh");
    assert_eq!((m.report.components_kept, m.report.components_dropped, m.report.voxels_dropped), (1, 1, 1));
    assert_eq!(m.report.warnings.len(), 1);
    let parts =
        mesh_organ_components(&labels, 1, &MeshParams { min_component_ml: 0.0, ..raw_params() }).expect("meshes");
    assert_eq!(parts.len(), 2);
    assert!(parts[0].report.qa.volume_ml > parts[1].report.qa.volume_ml);
    assert!(parts.iter().all(|p| p.report.qa.watertight));
}

#[test]
fn errors_say_what_is_wrong() {
    let empty = Volume::filled([8, 8, 8], IDENTITY, 0u8);
    let e = mesh_organ(&empty, 1, &MeshParams::default()).expect_err("absent");
    assert!(matches!(e, MeshError::LabelAbsent { label: 1 }), "{e}");
    assert!(e.to_string().contains("absent"));

    let mut speck = empty.clone();
    speck.data[100] = 2;
    let e = mesh_organ(&speck, 2, &MeshParams::default()).expect_err("speck");
    assert!(matches!(e, MeshError::OnlySpecks { components: 1, voxels: 1, .. }), "{e}");
    assert!(e.to_string().contains("min_component_ml"));
    // Asked for, a speck meshes (as an octahedron) and survives the whole pipeline.
    let m = mesh_organ(&speck, 2, &MeshParams { min_component_ml: 0.0, ..MeshParams::default() }).expect("speck mesh");
    assert!(m.report.qa.watertight && m.mesh.triangles.len() >= 4);
    let e =
        mesh_organ(&speck, 2, &MeshParams { min_component_ml: 0.0, gaussian_sigma_mm: 3.0, ..MeshParams::default() })
            .expect_err("smoothed away");
    assert!(matches!(e, MeshError::SmoothedAway { .. }), "{e}");

    let mut bad = speck.clone();
    bad.data.pop();
    assert!(matches!(mesh_organ(&bad, 2, &MeshParams::default()), Err(MeshError::BadLabelMap(_))));
    let e = mesh_organ(&speck, 2, &MeshParams { decimate_ratio: 0.0, ..MeshParams::default() }).expect_err("param");
    assert!(e.to_string().contains("decimate_ratio"), "{e}");

    let dir = tempfile::tempdir().expect("a temp dir");
    let path = dir.path().join("empty.ply");
    assert!(matches!(write_mesh(&path, &Mesh::default(), MeshFormat::Ply), Err(MeshError::EmptyMesh { .. })));
    assert!(!path.exists());
}

#[test]
fn write_mesh_replaces_atomically() {
    let m = mesh_organ(&sphere(6.0, [false; 3]), 1, &MeshParams::default()).expect("mesh");
    let dir = tempfile::tempdir().expect("a temp dir");
    for f in MeshFormat::ALL {
        let path = dir.path().join(format!("sphere.{}", f.extension()));
        write_mesh(&path, &m.mesh, f).expect("written");
        write_mesh(&path, &m.mesh, f).expect("rewritten");
        assert_eq!(std::fs::read(&path).expect("read"), export::encode(&m.mesh, Some(&m.normals), f));
        assert_eq!(MeshFormat::from_path(&path), Some(f));
    }
    assert_eq!(std::fs::read_dir(dir.path()).expect("list").count(), 4, "no temporary files left");
}

#[test]
fn params_are_strict_toml_and_json() {
    let p: MeshParams = serde_json::from_str(r#"{"smoothing": "taubin", "formats": ["ply", "glb"]}"#).expect("params");
    assert_eq!(p.smoothing, SmoothingMethod::Taubin);
    assert_eq!(p.pass_band, 0.1);
    let e = serde_json::from_str::<MeshParams>(r#"{"pass_bnd": 0.1}"#).expect_err("unknown field");
    assert!(e.to_string().contains("pass_bnd"));
    let round: MeshParams =
        serde_json::from_value(serde_json::to_value(MeshParams::default()).expect("json")).expect("back");
    assert_eq!(round, MeshParams::default());
    assert!(MeshParams::default().validate().is_ok());
}

fn random_mask(dims: [usize; 3], bits: &[bool]) -> LabelMap {
    let mut v = Volume::filled(dims, IDENTITY, 0u8);
    for (d, &b) in v.data.iter_mut().zip(bits) {
        *d = b as u8;
    }
    v
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn random_masks_give_closed_manifolds(
        dims in (1usize..7, 1usize..7, 1usize..7),
        bits in proptest::collection::vec(any::<bool>(), 216),
        sigma in prop_oneof![Just(0.0), 0.3f64..1.2],
    ) {
        let dims = [dims.0, dims.1, dims.2];
        let labels = random_mask(dims, &bits);
        let mesh = marching_cubes::marching_cubes(&labels, sigma);
        let n = labels.data.iter().filter(|&&v| v == 1).count();
        if sigma == 0.0 {
            prop_assert_eq!(mesh.is_empty(), n == 0);
        }
        if !mesh.is_empty() {
            let t = topology(&mesh);
            prop_assert!(t.is_closed_manifold(), "{:?}", t);
            prop_assert!(mesh.signed_volume_mm3() > 0.0);
            let mut d = mesh.clone();
            decimate::decimate(&mut d, 0.2, None);
            let td = topology(&d);
            prop_assert!(td.is_closed_manifold(), "{:?}", td);
            prop_assert_eq!(td.genus(), t.genus());
            prop_assert_eq!(td.components, t.components);
        }
    }
}
