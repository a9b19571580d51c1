//! Depth exactness on analytic targets, fill rule, culling, determinism.

use super::*;
use crate::pose::rotation_vector;
use crate::shapes::{icosphere, square_facing_minus_z};

const W: u32 = 224;
const H: u32 = 224;

/// A camera at the scene origin looking along +z (scene frame = optical frame).
fn view() -> View {
    View {
        width: W,
        height: H,
        fx: 200.0,
        fy: 200.0,
        cx: f64::from(W) / 2.0,
        cy: f64::from(H) / 2.0,
        scene_to_camera: Rigid::IDENTITY,
        z_near: 1.0,
        z_far: 5000.0,
    }
}

fn ray(v: &View, i: u32, j: u32) -> [f64; 3] {
    [(f64::from(i) + 0.5 - v.cx) / v.fx, (f64::from(j) + 0.5 - v.cy) / v.fy, 1.0]
}

fn render(items: &[DrawItem<'_>]) -> RgbdFrame {
    let mut out = RgbdFrame::default();
    Rasteriser::new().render(&view(), items, &Lighting::default(), &mut out);
    out
}

fn item(mesh: &RenderMesh, pose: Rigid) -> DrawItem<'_> {
    DrawItem::new(mesh, pose, Shading::lambert([0.8, 0.5, 0.4]))
}

#[test]
fn fronto_parallel_plane_has_its_distance_everywhere() {
    let plane = RenderMesh::smooth(&square_facing_minus_z(2000.0, 16));
    for d in [57.0, 123.4, 150.0, 999.6] {
        let out = render(&[item(&plane, Rigid::new(Rigid::IDENTITY.rotation, [0.0, 0.0, d]))]);
        let want = d.round() as u16;
        assert!(out.depth_mm.iter().all(|&z| z == want), "d = {d}: {:?}", &out.depth_mm[..4]);
        // Facing the headlight: lit, not background.
        assert!(out.rgb.chunks(3).all(|p| p[0] > 100));
    }
}

#[test]
fn inclined_plane_depth_is_exact_to_a_millimetre() {
    let plane = RenderMesh::smooth(&square_facing_minus_z(600.0, 7));
    let rot = rotation_vector([0.5, 0.3, 0.0]);
    let d = 180.0;
    let v = view();
    let out = render(&[item(&plane, Rigid::new(rot, [10.0, -5.0, d]))]);
    // Plane through (10, −5, d) with normal rot · (0, 0, 1).
    let n = [rot[0][2], rot[1][2], rot[2][2]];
    let p0 = [10.0, -5.0, d];
    let c = n[0] * p0[0] + n[1] * p0[1] + n[2] * p0[2];
    let mut checked = 0;
    for j in 0..H {
        for i in 0..W {
            let r = ray(&v, i, j);
            let z = c / (n[0] * r[0] + n[1] * r[1] + n[2] * r[2]);
            let got = f64::from(out.depth_mm[(j * W + i) as usize]);
            // Rounding (½ mm) plus the 1/16-pixel vertex snapping on a steep plane.
            assert!((got - z).abs() <= 0.5 + 0.1, "pixel ({i}, {j}): {got} vs {z}");
            checked += 1;
        }
    }
    assert_eq!(checked, W * H);
}

#[test]
fn sphere_depth_is_exact_to_a_millimetre() {
    let r = 30.0;
    let c = [5.0, -3.0, 200.0];
    let sphere = RenderMesh::smooth(&icosphere(r, 5));
    let v = view();
    let out = render(&[item(&sphere, Rigid::new(Rigid::IDENTITY.rotation, c))]);
    let (mut inside, mut outside) = (0, 0);
    for j in 0..H {
        for i in 0..W {
            let d = ray(&v, i, j);
            let (dd, dc, cc) = (
                d.iter().map(|x| x * x).sum::<f64>(),
                d.iter().zip(c).map(|(a, b)| a * b).sum::<f64>(),
                c.iter().map(|x| x * x).sum::<f64>(),
            );
            let disc = dc * dc - dd * (cc - r * r);
            let got = out.depth_mm[(j * W + i) as usize];
            // How far the ray passes from the centre, as a fraction of the radius.
            let miss = ((cc - dc * dc / dd).max(0.0)).sqrt() / r;
            if disc < 0.0 {
                // Vertex snapping (1/16 pixel) may reach a hair beyond the silhouette.
                if miss > 1.01 {
                    assert_eq!(got, 0, "pixel ({i}, {j}) outside the sphere");
                    outside += 1;
                }
                continue;
            }
            let z = (dc - disc.sqrt()) / dd;
            if miss < 0.97 {
                assert!((f64::from(got) - z).abs() <= 1.0, "pixel ({i}, {j}): {got} vs {z}");
                if miss < 0.7 {
                    // Where the surface is not steep: the rounding alone.
                    assert!((f64::from(got) - z).abs() <= 0.5 + 0.05, "pixel ({i}, {j}): {got} vs {z}");
                }
                inside += 1;
            } else if got != 0 {
                // Rim pixels (grazing rays, depth changing by millimetres per pixel): the
                // inscribed polygon may miss them; where it hits, it is close.
                assert!((f64::from(got) - z).abs() <= 3.0, "rim pixel ({i}, {j}): {got} vs {z}");
            }
        }
    }
    assert!(inside > 2000 && outside > 40000, "{inside} inside, {outside} outside");
}

#[test]
fn back_faces_are_culled_and_nearer_surfaces_win() {
    let plane = RenderMesh::smooth(&square_facing_minus_z(2000.0, 2));
    // Turned to face away: invisible unless double-sided.
    let away = Rigid::new(rotation_vector([std::f64::consts::PI, 0.0, 0.0]), [0.0, 0.0, 100.0]);
    let out = render(&[item(&plane, away)]);
    assert!(out.depth_mm.iter().all(|&z| z == 0));
    let out = render(&[DrawItem { double_sided: true, ..item(&plane, away) }]);
    assert!(out.depth_mm.iter().all(|&z| z == 100));
    // Two planes: the nearer wins whichever comes first.
    let near = item(&plane, Rigid::new(Rigid::IDENTITY.rotation, [0.0, 0.0, 80.0]));
    let far = item(&plane, Rigid::new(Rigid::IDENTITY.rotation, [0.0, 0.0, 90.0]));
    assert!(render(&[near, far]).depth_mm.iter().all(|&z| z == 80));
    assert!(render(&[far, near]).depth_mm.iter().all(|&z| z == 80));
    // Beyond z_far: nothing.
    let beyond = item(&plane, Rigid::new(Rigid::IDENTITY.rotation, [0.0, 0.0, 6000.0]));
    assert!(render(&[beyond]).depth_mm.iter().all(|&z| z == 0));
}

#[test]
fn same_bytes_on_any_number_of_threads() {
    let sphere = RenderMesh::smooth(&icosphere(25.0, 4));
    let plane = RenderMesh::smooth(&square_facing_minus_z(400.0, 5));
    let items = [
        item(&sphere, Rigid::new(Rigid::IDENTITY.rotation, [0.0, 0.0, 150.0])),
        item(&plane, Rigid::new(rotation_vector([0.2, -0.4, 0.1]), [0.0, 0.0, 170.0])),
    ];
    let frames: Vec<RgbdFrame> = [1, 3]
        .map(|n| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
            pool.install(|| render(&items))
        })
        .into();
    assert_eq!(frames[0], frames[1]);
}
