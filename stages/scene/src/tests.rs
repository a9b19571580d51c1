//! Scene placement on phantoms whose tumour side is known.

use std::collections::BTreeMap;

use surgforge_mesh::quality::SurfaceGrid;
use surgforge_mesh::{MeshParams, mesh_organ};

use super::*;
use crate::geometry::quat_rotate;

pub(crate) use crate::fixture::PhantomCase as Case;

/// A sample-sized phantom, canonicalised to RAS like the ct stage does, meshed like
/// manifests/sample.toml.
pub(crate) fn case(seed: u64) -> Case {
    crate::fixture::phantom_case(seed)
}

fn max_spacing(l: &LabelMap) -> f64 {
    l.spacing().iter().copied().fold(0.0, f64::max)
}

/// Everything the acceptance asks of one placement.
fn check_placement(p: &ScenePlacement, labels: &LabelMap) {
    // The kidney's centroid is at the origin.
    let (_, c) = solid_centroid(&p.kidney).unwrap();
    assert!(norm(c) < 1e-6, "kidney centroid {c:?}");
    // The path is closed (evenly spaced all the way round), on both surfaces within a voxel.
    let n = p.path.len();
    assert!(n >= 10, "{n} path points");
    let step = p.record.cutting_path.spacing;
    for i in 0..n {
        let d = dist(p.path[i], p.path[(i + 1) % n]);
        assert!(d <= step + 1e-9 && d > 0.0, "gap {d} vs step {step}");
    }
    let voxel = max_spacing(labels);
    let points = Mesh { vertices: p.path.clone(), triangles: vec![] };
    let on_t = SurfaceGrid::new(&p.tumour, &points).distances(&p.path);
    let on_k = SurfaceGrid::new(&p.kidney, &points).distances(&p.path);
    let (mt, mk) = (on_t.iter().copied().fold(0.0, f64::max), on_k.iter().copied().fold(0.0, f64::max));
    assert!(mt < voxel && mk < voxel, "path off the surfaces: tumour {mt} mm, kidney {mk} mm");
    // Clockwise in the image, starting at the leftmost point.
    assert_eq!(p.path_pixels.len(), n);
    assert!(screen_clockwise_area2(&p.path_pixels) > 0.0);
    let min_u = p.path_pixels.iter().map(|q| q[0]).fold(f64::INFINITY, f64::min);
    assert_eq!(p.path_pixels[0][0], min_u);
    // The camera looks at the tumour from outside along the outward normal, in front of it.
    assert!(dot(p.normal, p.tumour_centroid) > 0.0);
    let fwd = quat_rotate(p.camera.quaternion(), [0.0, 0.0, 1.0]);
    assert!(dist(fwd, scale(p.normal, -1.0)) < 1e-9);
    let centre = p.camera.project(p.tumour_centroid).unwrap();
    assert!((centre[0] - p.camera.cx).abs() < 1e-6 && (centre[1] - p.camera.cy).abs() < 1e-6);
    // Every path pixel is inside the image.
    for q in &p.path_pixels {
        assert!(q[0] >= 0.0 && q[0] < p.camera.width as f64 && q[1] >= 0.0 && q[1] < p.camera.height as f64);
    }
    // Cauter left of the tumour, grasper right, in the image; unit quaternions.
    let u = |x: V3| p.camera.project(x).unwrap()[0];
    assert!(u(p.cauter.position) < centre[0] && centre[0] < u(p.grasper.position));
    for q in [p.camera.quaternion(), p.cauter.quaternion(), p.grasper.quaternion()] {
        assert!((q.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-12);
    }
    let exposed = p.exposed_fraction;
    assert!(exposed > 0.05 && exposed < 0.95, "exposed {exposed}");
}

#[test]
fn side_matches_the_phantom_truth_over_seeds() {
    let params = SceneParams::default();
    let mut sides = Vec::new();
    for seed in [1, 2, 3, 4, 5, 7] {
        let c = case(seed);
        let p = place(&c.labels, &c.meshes, &c.values, &params, "base").unwrap();
        assert_eq!(p.side, c.truth.tumour_side, "seed {seed}");
        check_placement(&p, &c.labels);
        // The tumour's centroid agrees with the phantom's (a third protrudes, so within a radius).
        let tw = add(scale(p.tumour_centroid, 1.0), p.kidney_centroid_world_mm);
        assert!(dist(tw, c.truth.tumour_centre_mm) < c.truth.tumour_radius_mm, "seed {seed}");
        sides.push(p.side);
    }
    assert!(sides.contains(&"left") && sides.contains(&"right"), "{sides:?}");
}

fn files_of(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(dir).unwrap().to_path_buf(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn build_writes_deterministic_scenes_and_variants_that_keep_contact_and_differ() {
    let c = case(1);
    let params = SceneParams { variants: 2, variant_seed: 7, ..SceneParams::default() };
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let m = build_scene(&c.labels, &c.meshes, &c.values, &params, a.path()).unwrap();
    build_scene(&c.labels, &c.meshes, &c.values, &params, b.path()).unwrap();
    assert_eq!(m["scenes"], 3);
    let (fa, fb) = (files_of(a.path()), files_of(b.path()));
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (k, v) in &fa {
        assert!(&fb[k] == v, "{} differs between runs", k.display());
    }
    for f in ["scene.json", "scene.scn", "kidney_target.obj", "kidney_target.stl", "tumor_target.ply", "cyst.obj"] {
        assert!(fa.contains_key(Path::new(f)), "{f} missing");
    }
    let base: Value = serde_json::from_slice(&fa[Path::new("scene.json")]).unwrap();
    assert_eq!(base["variants"].as_array().unwrap().len(), 2);
    let world = |r: &Value| -> V3 {
        let c: Vec<f64> =
            r["frame"]["kidney_centroid_ct_mm"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        let t: Vec<f64> = r["tumour"]["centroid"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        [c[0] + t[0], c[1] + t[1], c[2] + t[2]]
    };
    let mut ids = vec![base["scene_id"].as_str().unwrap().to_string()];
    let mut sites = vec![world(&base)];
    for v in base["variants"].as_array().unwrap() {
        let dir = a.path().join(v["dir"].as_str().unwrap());
        let rec: Value = serde_json::from_slice(&std::fs::read(dir.join("scene.json")).unwrap()).unwrap();
        ids.push(rec["scene_id"].as_str().unwrap().to_string());
        // Contact kept: a contact line exists, and part of the tumour is embedded.
        let exposed = rec["tumour"]["exposed_surface_fraction"].as_f64().unwrap();
        assert!(exposed > 0.05 && exposed < 0.95, "exposed {exposed}");
        assert!(rec["cutting_path"]["points"].as_array().unwrap().len() >= 10);
        assert_eq!(rec["kidney"]["side"], base["kidney"]["side"]);
        let shift = rec["variant"]["shift_mm"].as_f64().unwrap();
        assert!(shift >= params.variant_min_shift_mm && shift <= params.variant_max_shift_mm);
        assert!(dir.join("scene.scn").exists() && dir.join("tumor_target.stl").exists());
        sites.push(world(&rec));
    }
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), 3, "scene ids must differ");
    for i in 0..sites.len() {
        for j in i + 1..sites.len() {
            assert!(dist(sites[i], sites[j]) > 3.0, "scenes {i} and {j} put the tumour at the same place");
        }
    }
}

#[test]
fn variants_place_with_every_check() {
    let c = case(2);
    let params = SceneParams { variants: 1, ..SceneParams::default() };
    let base = place(&c.labels, &c.meshes, &c.values, &params, "base").unwrap();
    let v = variants::make_variant(&c.labels, &c.meshes, &c.values, &params, &base, 1).unwrap();
    assert_eq!(v.placement.scene_id, "variant-01");
    // The variant's own label map is not kept; check against the original grid's spacing.
    check_placement(&v.placement, &c.labels);
}

#[test]
fn size_and_shape_variants_change_the_tumour_and_keep_contact() {
    let c = case(2);
    let params =
        SceneParams { size_variants: vec![0.8, 1.3], shape_variants: 2, variant_seed: 3, ..SceneParams::default() };
    let base = place(&c.labels, &c.meshes, &c.values, &params, "base").unwrap();
    let v0 = base.record.tumour.volume_ml;
    for (i, f) in [0.8f64, 1.3].into_iter().enumerate() {
        let id = format!("size-{:02}", i + 1);
        let v = variants::make_reshaped(
            &c.labels,
            &c.meshes,
            &c.values,
            &params,
            &base,
            variants::Reshape::Size(f),
            1,
            &id,
        )
        .unwrap();
        assert_eq!(v.placement.scene_id, id);
        check_placement(&v.placement, &c.labels);
        let ratio = v.placement.record.tumour.volume_ml / v0;
        // Voxelised: within a voxel layer of the exact scale³.
        assert!((ratio / f.powi(3) - 1.0).abs() < 0.3, "{id}: volume × {ratio} for scale {f}");
        assert_eq!(v.info.kind.as_deref(), Some("size"));
    }
    let shapes: Vec<_> = (1..=2)
        .map(|n| {
            let v = variants::make_reshaped(
                &c.labels,
                &c.meshes,
                &c.values,
                &params,
                &base,
                variants::Reshape::Shape(n),
                2 + n,
                &format!("shape-{n:02}"),
            )
            .unwrap();
            check_placement(&v.placement, &c.labels);
            assert!(v.info.elongation.unwrap() > 1.2 && !v.info.lobes.as_ref().unwrap().is_empty());
            v.placement.tumour.vertices.clone()
        })
        .collect();
    assert_ne!(shapes[0], shapes[1], "two seeded shapes differ");
    // The deformation's inverse is exact.
    let d = variants::deform_of(variants::Reshape::Shape(1), [1.0, 2.0, 3.0], 9);
    for p in [[4.0, -2.0, 7.5], [1.0, 2.0, 13.0], [-20.0, 5.0, 3.0]] {
        let back = d.inverse(d.forward(p));
        assert!(dist(back, p) < 1e-9, "{p:?} -> {back:?}");
    }
}

#[test]
fn metres_scale_everything_and_keep_the_origin() {
    let c = case(3);
    let mm = place(&c.labels, &c.meshes, &c.values, &SceneParams::default(), "base").unwrap();
    let m = place(&c.labels, &c.meshes, &c.values, &SceneParams { units: Units::M, ..SceneParams::default() }, "base")
        .unwrap();
    assert!(norm(solid_centroid(&m.kidney).unwrap().1) < 1e-9);
    assert!(dist(scale(mm.tumour_centroid, 1e-3), m.tumour_centroid) < 1e-9);
    assert_eq!(m.record.units, "m");
    assert_eq!(m.world_to_scene[0][0], 1e-3);
}

fn blob(l: &mut LabelMap, centre: V3, radius: f64, value: u8) {
    let [nx, ny, nz] = l.dims;
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                if dist(l.world([i as f64, j as f64, k as f64]), centre) <= radius {
                    let n = l.index(i, j, k);
                    l.data[n] = value;
                }
            }
        }
    }
}

#[test]
fn no_tumour_and_a_tumour_touching_no_kidney_are_errors() {
    let c = case(1);
    let params = SceneParams::default();
    let mut none = c.labels.clone();
    none.data.iter_mut().filter(|v| **v == 2).for_each(|v| *v = 1);
    let out = tempfile::tempdir().unwrap();
    let e = build_scene(&none, &c.meshes, &c.values, &params, out.path()).unwrap_err();
    assert!(matches!(e, SceneError::NoTumour { label: 2 }), "{e}");
    assert!(std::fs::read_dir(out.path()).unwrap().next().is_none(), "nothing written on error");

    let mut apart = c.labels.clone();
    apart.data.iter_mut().filter(|v| **v == 2).for_each(|v| *v = 0);
    blob(&mut apart, [0.0, 60.0, 0.0], 10.0, 2); // anterior midline, far from both kidneys
    let e = place(&apart, &c.meshes, &c.values, &params, "base").unwrap_err();
    assert!(matches!(e, SceneError::TumourTouchesNoKidney { tumour_components: 1, .. }), "{e}");
    let e = place(&c.labels, &c.meshes, &BTreeMap::from([("kidney".to_string(), 1)]), &params, "x").unwrap_err();
    assert!(matches!(e, SceneError::MissingLabel { .. }), "{e}");
}

#[test]
fn two_tumours_follow_the_policy() {
    let c = case(1);
    let mut two = c.labels.clone();
    // A small second tumour on the other kidney's lateral pole.
    let other = c.truth.kidney_centres_mm[if c.truth.tumour_side == "right" { 1 } else { 0 }];
    let lateral = [other[0] + other[0].signum() * 33.0, other[1], other[2]];
    blob(&mut two, lateral, 6.0, 2);
    let mp = MeshParams { decimate_ratio: 0.5, ..MeshParams::default() };
    let mut meshes = c.meshes.clone();
    meshes.insert("tumor".into(), mesh_organ(&two, 2, &mp).unwrap().mesh);
    let largest = place(&two, &meshes, &c.values, &SceneParams::default(), "base").unwrap();
    assert_eq!(largest.side, c.truth.tumour_side);
    assert_eq!(largest.record.tumour.components, 2);
    assert_eq!(largest.record.tumour.other_components.len(), 1);
    check_placement(&largest, &two);
    let strict = SceneParams { multiple_tumours: MultipleTumours::Error, ..SceneParams::default() };
    let e = place(&two, &meshes, &c.values, &strict, "base").unwrap_err();
    assert!(matches!(e, SceneError::MultipleTumours { count: 2, .. }), "{e}");
}

#[test]
fn sofa_scene_uses_documented_components_and_existing_files() {
    // Component names taken from SOFA's documentation (sofa-framework/doc, components/*).
    const ALLOWED: [&str; 27] = [
        "Node",
        "RequiredPlugin",
        "DefaultAnimationLoop",
        "CollisionPipeline",
        "BruteForceBroadPhase",
        "BVHNarrowPhase",
        "MinProximityIntersection",
        "CollisionResponse",
        "InteractiveCamera",
        "EulerImplicitSolver",
        "CGLinearSolver",
        "MeshOBJLoader",
        "MeshSTLLoader",
        "SparseGridTopology",
        "MeshTopology",
        "MechanicalObject",
        "UniformMass",
        "HexahedronFEMForceField",
        "BoxROI",
        "FixedProjectiveConstraint",
        "OglModel",
        "BarycentricMapping",
        "TriangleCollisionModel",
        "LineCollisionModel",
        "PointCollisionModel",
        "SphereCollisionModel",
        "RigidMapping",
    ];
    let c = case(4);
    let out = tempfile::tempdir().unwrap();
    build_scene(&c.labels, &c.meshes, &c.values, &SceneParams::default(), out.path()).unwrap();
    let text = std::fs::read_to_string(out.path().join("scene.scn")).unwrap();
    // Element names and file references, read back from the text.
    let mut names = Vec::new();
    for part in text.split('<').skip(1) {
        if part.starts_with('?') || part.starts_with('!') || part.starts_with('/') {
            continue;
        }
        names.push(part.split(|ch: char| ch.is_whitespace() || ch == '/' || ch == '>').next().unwrap().to_string());
    }
    for n in &names {
        assert!(ALLOWED.contains(&n.as_str()), "component {n} is not on the list");
    }
    for needed in
        ["SparseGridTopology", "HexahedronFEMForceField", "EulerImplicitSolver", "OglModel", "InteractiveCamera"]
    {
        assert!(names.iter().any(|n| n == needed), "{needed} missing");
    }
    for attr in ["filename=\"", "fileTopology=\""] {
        for piece in text.split(attr).skip(1) {
            let f = piece.split('"').next().unwrap();
            assert!(out.path().join(f).is_file(), "{f} referenced but missing");
        }
    }
    assert!(text.contains("youngModulus=\"180.32\"") && text.contains("poissonRatio=\"-0.057\""));
    assert!(text.contains("youngModulus=\"5\"") && text.contains("poissonRatio=\"-0.8\""));
}
