//! Mesh files back into a [`Mesh`]: binary little-endian (and big-endian) or ASCII PLY, binary or ASCII STL,
//! Wavefront OBJ and GLB, plus [`inspect_mesh`], the summary behind `pipeline inspect FILE --json`.
//!
//! The decoders are pure functions over bytes ([`decode`]); [`read_mesh`] only reads the file and
//! picks the format ([`detect_format`]: the content's magic first, then the extension). Every
//! decoder checks lengths and counts against the bytes it has before it allocates or indexes, so
//! truncated or garbage input gives a [`DecodeError`] naming what is wrong, never a panic.
//!
//! What comes back, per format:
//! - PLY: every vertex of the `vertex` element (x y z, any scalar type), the `face` element's
//!   `vertex_indices` (or `vertex_index`) lists, polygons triangulated as fans;
//! - STL: binary, or ASCII with one or several `solid`s (keywords in any case); identical corners
//!   (bit-identical positions, −0 = +0) welded into one vertex, in order of first appearance;
//! - OBJ: `v` and `f` (indices `a`, `a/b`, `a//c`, `a/b/c`, 1-based or negative), polygons as fans;
//!   all other statements are skipped;
//! - GLB: every triangle primitive of every mesh (POSITION float32 VEC3 and u8/u16/u32 indices, or
//!   none) from the embedded BIN chunk, metres turned back into millimetres; node transforms are not
//!   applied (our exporter writes none).
//!
//! Text marked with a byte-order mark (UTF-16 LE/BE, UTF-8) is read as the same text unmarked.
//!
//! Positions must be finite and indices must name a vertex; a mesh may still be open or
//! non-manifold, which [`inspect_mesh`] reports.

mod glb;
mod obj;
mod ply;
mod stl;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::MeshError;
use crate::cleanup::topology;
use crate::export::MeshFormat;
use crate::mesh::Mesh;

/// Why bytes are not a mesh of the given format.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The bytes end before what the header or the structure so far announces.
    #[error("truncated: {0}")]
    Truncated(String),
    /// The bytes break the format's rules.
    #[error("malformed: {0}")]
    Malformed(String),
    /// A valid file that uses something this reader does not handle.
    #[error("unsupported: {0}")]
    Unsupported(String),
}

/// The format of a mesh file: PLY and GLB by their magic bytes, otherwise by the extension, and a
/// file whose length is exactly that of a binary STL with its triangle count as a last resort.
pub fn detect_format(path: &Path, bytes: &[u8]) -> Option<MeshFormat> {
    if bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n") {
        return Some(MeshFormat::Ply);
    }
    if bytes.starts_with(b"glTF") {
        return Some(MeshFormat::Glb);
    }
    if let Some(f) = MeshFormat::from_path(path) {
        return Some(f);
    }
    (stl::is_binary_stl(bytes) || stl::is_ascii_stl(bytes)).then_some(MeshFormat::Stl)
}

/// Decodes `bytes` as `format` (pure; see the module documentation for what each format gives).
/// Text that starts with a byte-order mark is UTF-16 (little or big endian) or UTF-8, as Windows
/// tools write it, and is read as the same text without the mark.
pub fn decode(bytes: &[u8], format: MeshFormat) -> Result<Mesh, DecodeError> {
    decode_unmarked(&unicode_text(bytes)?, format)
}

/// The bytes as UTF-8 without a byte-order mark: UTF-16 LE/BE (marked) transcoded, a UTF-8 mark
/// dropped; anything else (binary formats included) unchanged.
fn unicode_text(bytes: &[u8]) -> Result<std::borrow::Cow<'_, [u8]>, DecodeError> {
    use std::borrow::Cow;
    let units = |big: bool| {
        let body = &bytes[2..];
        if !body.len().is_multiple_of(2) {
            return Err(DecodeError::Truncated(format!("UTF-16 text of {} bytes (an odd count)", bytes.len())));
        }
        let it = body
            .chunks_exact(2)
            .map(|c| if big { u16::from_be_bytes([c[0], c[1]]) } else { u16::from_le_bytes([c[0], c[1]]) });
        let mut text = String::with_capacity(body.len() / 2);
        for (i, c) in char::decode_utf16(it).enumerate() {
            text.push(c.map_err(|_| DecodeError::Malformed(format!("invalid UTF-16 at code unit {}", i + 1)))?);
        }
        Ok(Cow::Owned(text.into_bytes()))
    };
    match bytes {
        // A binary STL's 80-byte header is free: one may start with a mark's bytes.
        _ if stl::is_binary_stl(bytes) => Ok(Cow::Borrowed(bytes)),
        [0xFF, 0xFE, ..] => units(false),
        [0xFE, 0xFF, ..] => units(true),
        [0xEF, 0xBB, 0xBF, rest @ ..] => Ok(Cow::Borrowed(rest)),
        _ => Ok(Cow::Borrowed(bytes)),
    }
}

fn decode_unmarked(bytes: &[u8], format: MeshFormat) -> Result<Mesh, DecodeError> {
    let mesh = match format {
        MeshFormat::Ply => ply::decode_ply(bytes)?,
        MeshFormat::Stl => stl::decode_stl(bytes)?,
        MeshFormat::Obj => obj::decode_obj(bytes)?,
        MeshFormat::Glb => glb::decode_glb(bytes)?,
    };
    check_mesh(&mesh)?;
    Ok(mesh)
}

/// Reads a mesh file (format from [`detect_format`]); positions in millimetres.
pub fn read_mesh(path: &Path) -> Result<Mesh, MeshError> {
    read_with_format(path).map(|(mesh, _)| mesh)
}

fn read_with_format(path: &Path) -> Result<(Mesh, MeshFormat), MeshError> {
    let raw = std::fs::read(path).map_err(|source| MeshError::Io { path: path.to_path_buf(), source })?;
    let decode_err = |format, source| MeshError::Decode { path: path.to_path_buf(), format, source };
    let fallback = MeshFormat::from_path(path).unwrap_or(MeshFormat::Obj);
    let bytes = unicode_text(&raw).map_err(|e| decode_err(fallback, e))?;
    let format = detect_format(path, &bytes).ok_or_else(|| MeshError::UnknownFormat { path: path.to_path_buf() })?;
    let mesh = decode_unmarked(&bytes, format).map_err(|e| decode_err(format, e))?;
    Ok((mesh, format))
}

/// What `pipeline inspect FILE --json` prints for a mesh file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeshInspect {
    pub path: PathBuf,
    pub format: MeshFormat,
    /// Vertices in the file (after welding, for STL).
    pub vertices: usize,
    pub triangles: usize,
    /// Every edge has two triangles wound in opposite directions.
    pub watertight: bool,
    /// No edge with more than two triangles, no pinched vertex, no degenerate triangle.
    pub manifold: bool,
    /// Edge-connected components of triangles.
    pub components: usize,
    /// V − E + F over the used vertices.
    pub euler_characteristic: i64,
    /// Total genus; absent unless the mesh is a closed manifold.
    pub genus: Option<i64>,
    /// Signed enclosed volume, millilitres (meaningful when watertight; negative for inward
    /// winding).
    pub volume_ml: f64,
    /// Surface area, mm².
    pub area_mm2: f64,
    /// Axis-aligned bounds `[min, max]`, mm; absent for a file without vertices.
    pub bounds: Option<[[f64; 3]; 2]>,
}

/// Reads a mesh file and measures it.
pub fn inspect_mesh(path: &Path) -> Result<MeshInspect, MeshError> {
    let (mesh, format) = read_with_format(path)?;
    Ok(inspect(&mesh, path, format))
}

fn inspect(mesh: &Mesh, path: &Path, format: MeshFormat) -> MeshInspect {
    let t = topology(mesh);
    MeshInspect {
        path: path.to_path_buf(),
        format,
        vertices: mesh.vertices.len(),
        triangles: mesh.triangles.len(),
        watertight: t.triangles > 0 && t.is_watertight(),
        manifold: t.is_manifold(),
        components: t.components,
        euler_characteristic: t.euler_characteristic(),
        genus: t.is_closed_manifold().then(|| t.genus()),
        volume_ml: mesh.signed_volume_mm3() / 1000.0,
        area_mm2: mesh.area_mm2(),
        bounds: mesh.bounds().map(|(lo, hi)| [lo, hi]),
    }
}

/// Finite positions and in-range indices: what every later step relies on.
fn check_mesh(mesh: &Mesh) -> Result<(), DecodeError> {
    if let Some(i) = mesh.vertices.iter().position(|v| v.iter().any(|c| !c.is_finite())) {
        return Err(DecodeError::Malformed(format!("vertex {i} has a non-finite coordinate")));
    }
    let n = mesh.vertices.len();
    if let Some((ti, t)) = mesh.triangles.iter().enumerate().find(|(_, t)| t.iter().any(|&v| v as usize >= n)) {
        return Err(DecodeError::Malformed(format!("triangle {ti} {t:?} names a vertex beyond the {n} vertices")));
    }
    Ok(())
}

/// Fan-triangulates a polygon of vertex indices onto `out`.
fn push_fan(poly: &[u32], out: &mut Vec<[u32; 3]>) {
    for i in 1..poly.len().saturating_sub(1) {
        out.push([poly[0], poly[i], poly[i + 1]]);
    }
}

/// A vertex count as a `u32` index space, or the error that says it does not fit.
fn vertex_count_u32(n: u64, what: &str) -> Result<u32, DecodeError> {
    u32::try_from(n).map_err(|_| DecodeError::Unsupported(format!("{what}: {n} vertices do not fit 32-bit indices")))
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;
    use crate::cleanup::vertex_normals;
    use crate::export::encode;
    use crate::mesh::tests::unit_cube;

    /// A closed mesh with coordinates that are not exact in float32 and a negative octant.
    fn blob() -> Mesh {
        let mut m = unit_cube();
        for (i, v) in m.vertices.iter_mut().enumerate() {
            *v = [v[0] * 12.3 - 4.1, v[1] * 7.7 + 0.013 * i as f64, v[2] * -3.3 + 100.0];
        }
        m
    }

    fn assert_close(a: &Mesh, b: &Mesh, tol: f64) {
        assert_eq!(a.triangles, b.triangles);
        assert_eq!(a.vertices.len(), b.vertices.len());
        for (p, q) in a.vertices.iter().zip(&b.vertices) {
            for c in 0..3 {
                assert!((p[c] - q[c]).abs() <= tol, "{p:?} vs {q:?}");
            }
        }
    }

    #[test]
    fn round_trip_each_format() {
        let m = blob();
        let n = vertex_normals(&m);
        for format in MeshFormat::ALL {
            for normals in [None, Some(n.as_slice())] {
                let bytes = encode(&m, normals, format);
                assert_eq!(detect_format(Path::new("x"), &bytes).is_some(), format != MeshFormat::Obj);
                let back = decode(&bytes, format).unwrap_or_else(|e| panic!("{format:?}: {e}"));
                // float32 in the file; GLB in metres.
                let tol = if format == MeshFormat::Glb { 1e-4 } else { 1e-5 * 128.0 };
                if format == MeshFormat::Stl {
                    // Welded in order of first appearance: compare corner positions.
                    assert_eq!(back.vertices.len(), m.vertices.len());
                    assert_eq!(back.triangles.len(), m.triangles.len());
                    for (s, t) in back.triangles.iter().zip(&m.triangles) {
                        for c in 0..3 {
                            let (p, q) = (back.vertices[s[c] as usize], m.vertices[t[c] as usize]);
                            assert!((0..3).all(|a| (p[a] - q[a]).abs() <= tol), "{p:?} vs {q:?}");
                        }
                    }
                } else {
                    assert_close(&back, &m, tol);
                }
                let t = topology(&back);
                assert!(t.is_closed_manifold(), "{format:?}: {t:?}");
                assert!((back.signed_volume_mm3() / m.signed_volume_mm3() - 1.0).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn round_trip_sphere_through_files() {
        let labels = {
            use surgforge_ct::Volume;
            use surgforge_ct::volume::IDENTITY;
            let mut v = Volume::filled([20, 20, 20], IDENTITY, 0u8);
            for k in 0..20 {
                for j in 0..20 {
                    for i in 0..20 {
                        let d = [i, j, k].map(|c| c as f64 - 9.5);
                        let idx = v.index(i, j, k);
                        v.data[idx] = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < 49.0) as u8;
                    }
                }
            }
            v
        };
        let organ = crate::mesh_organ(&labels, 1, &crate::MeshParams::default()).expect("a sphere");
        let dir = tempfile::tempdir().expect("a temp dir");
        for format in MeshFormat::ALL {
            let path = dir.path().join(format!("s.{}", format.extension()));
            crate::write_mesh(&path, &organ.mesh, format).expect("written");
            let back = read_mesh(&path).expect("read back");
            assert_eq!(back.triangles.len(), organ.mesh.triangles.len(), "{format:?}");
            let info = inspect_mesh(&path).expect("inspected");
            assert_eq!(info.format, format);
            assert!(info.watertight && info.manifold, "{format:?}: {info:?}");
            assert_eq!((info.genus, info.components), (Some(0), 1));
            assert!((info.volume_ml / organ.report.qa.volume_ml - 1.0).abs() < 1e-4, "{info:?}");
            assert!(serde_json::to_string(&info).expect("JSON").contains("\"format\":\""));
        }
    }

    #[test]
    fn ascii_ply_with_quads_and_extra_properties() {
        let text = "ply\r\nformat ascii 1.0\r\ncomment x\r\nelement vertex 4\r\nproperty double x\r\n\
                    property float y\r\nproperty float z\r\nproperty uchar red\r\nelement face 1\r\n\
                    property list uchar int vertex_index\r\nproperty int flags\r\nend_header\r\n\
                    0 0 0 255\r\n1 0 0 1\r\n1 1 0 2\r\n0 1 0.5 3\r\n4 0 1 2 3 7\r\n";
        let m = decode(text.as_bytes(), MeshFormat::Ply).expect("ASCII PLY");
        assert_eq!(m.vertices[3], [0.0, 1.0, 0.5]);
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    }

    #[test]
    fn obj_index_forms() {
        let text = "# c\nv 0 0 0\nv 1 0 0\nv 1 1 0 1.0\nv 0 1 0\nvt 0 0\nvn 0 0 1\ng g\n\
                    f 1 2 3\nf 1/1 3/1 4/1\nf -4//1 -3//1 -2//1 -1//1\nf 1/1/1 2/1/1 3/1/1 # tail\n";
        let m = decode(text.as_bytes(), MeshFormat::Obj).expect("OBJ");
        assert_eq!(m.vertices.len(), 4);
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 1, 2], [0, 2, 3], [0, 1, 2]]);
    }

    /// A tetrahedron as CAD tools write ASCII STL: `solid`s named, indented, one in upper case.
    fn ascii_stl_solids() -> String {
        let facet = |n: &str, a: [&str; 3]| {
            format!(
                "  facet normal {n}\n    outer loop\n      vertex {}\n      vertex {}\n      vertex {}\n    endloop\n  endfacet\n",
                a[0], a[1], a[2]
            )
        };
        let (o, x, y, z) = ("0 0 0", "1e1 0 0", "0 +10. 0", "-0 .0 10.0");
        let first =
            format!("solid part one\n{}{}endsolid part one\n", facet("0 0 -1", [o, y, x]), facet("0 -1 0", [o, x, z]));
        let second = facet("0 0 1", [o, z, y]).to_uppercase() + &facet("1 1 1", [x, y, z]).to_uppercase();
        format!("{first}SOLID Part2\n{second}ENDSOLID Part2\n")
    }

    #[test]
    fn ascii_stl_with_several_solids_welds_into_one_mesh() {
        let m = decode(ascii_stl_solids().as_bytes(), MeshFormat::Stl).expect("ASCII STL");
        assert_eq!(m.vertices, vec![[0.0, 0.0, 0.0], [0.0, 10.0, 0.0], [10.0, 0.0, 0.0], [0.0, 0.0, 10.0]]);
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 3, 1], [2, 1, 3]]);
        assert!(topology(&m).is_closed_manifold());
        assert!((m.signed_volume_mm3() - 1000.0 / 6.0).abs() < 1e-9);
        // Found by content too, whatever the name.
        assert_eq!(detect_format(Path::new("part.txt"), ascii_stl_solids().as_bytes()), Some(MeshFormat::Stl));
    }

    #[test]
    fn utf16_and_marked_text_reads_as_the_same_text() {
        let obj = "v +1. 0 .5\r\nv 1e-3 +1 -.5\r\nv 0 0 1E+1\r\nusemtl a\r\nf -3 -2 -1\r\n";
        let plain = decode(obj.as_bytes(), MeshFormat::Obj).expect("OBJ");
        assert_eq!(plain.vertices, vec![[1.0, 0.0, 0.5], [1e-3, 1.0, -0.5], [0.0, 0.0, 10.0]]);
        let stl = ascii_stl_solids();
        for (text, format) in [(obj.to_string(), MeshFormat::Obj), (stl, MeshFormat::Stl)] {
            let want = decode(text.as_bytes(), format).expect("plain");
            let marked = format!("\u{feff}{text}");
            let le: Vec<u8> = marked.encode_utf16().flat_map(u16::to_le_bytes).collect();
            let be: Vec<u8> = marked.encode_utf16().flat_map(u16::to_be_bytes).collect();
            for bytes in [le, be, marked.into_bytes()] {
                assert_eq!(decode(&bytes, format).expect("marked"), want, "{format:?}");
            }
        }
    }

    #[test]
    fn stl_welds_exactly() {
        let m = unit_cube();
        let mut bytes = encode(&m, None, MeshFormat::Stl);
        // Turn one +0 into −0: still the same vertex.
        let at = 84 + 12;
        assert_eq!(&bytes[at..at + 4], &0f32.to_le_bytes());
        bytes[at..at + 4].copy_from_slice(&(-0f32).to_le_bytes());
        let back = decode(&bytes, MeshFormat::Stl).expect("STL");
        assert_eq!(back.vertices.len(), 8);
        assert!(topology(&back).is_closed_manifold());
    }

    #[test]
    fn clear_errors() {
        let m = unit_cube();
        let cases: Vec<(MeshFormat, Vec<u8>, &str)> = vec![
            (MeshFormat::Stl, encode(&m, None, MeshFormat::Stl)[..500].to_vec(), "truncated"),
            (MeshFormat::Stl, b"solid x\nfacet normal 0 0 1\n".to_vec(), "ASCII STL ends inside a facet"),
            (MeshFormat::Stl, b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nendloop\n".to_vec(), "line 6: a facet with 2 vertices"),
            (MeshFormat::Stl, b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 zero\n".to_vec(), "line 4: \"zero\" is not a number"),
            (MeshFormat::Obj, b"\xff\xfev\0 ".to_vec(), "odd count"),
            (MeshFormat::Ply, encode(&m, None, MeshFormat::Ply)[..200].to_vec(), "truncated"),
            (MeshFormat::Ply, b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec(), "truncated"),
            (MeshFormat::Ply, b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n0\n".to_vec(), "no y"),
            (MeshFormat::Obj, b"v 0 0 0\nf 1 2 3\n".to_vec(), "beyond"),
            (MeshFormat::Obj, b"v 0 0 0\nv 1 1 1\nv 2 0 0\nf 0 1 2\n".to_vec(), "line 4"),
            (MeshFormat::Obj, b"v 0 nan 0\n".to_vec(), "non-finite"),
            (MeshFormat::Glb, encode(&m, None, MeshFormat::Glb)[..300].to_vec(), "truncated"),
            (MeshFormat::Glb, b"glTF\x02\0\0\0\x0c\0\0\0".to_vec(), "truncated"),
        ];
        for (format, bytes, needle) in cases {
            let e = decode(&bytes, format).expect_err("an error").to_string();
            assert!(e.contains(needle), "{format:?}: {e}");
        }
        let dir = tempfile::tempdir().expect("a temp dir");
        let p = dir.path().join("garbage.bin");
        std::fs::write(&p, b"\x00\x01garbage").expect("written");
        let e = read_mesh(&p).expect_err("unknown").to_string();
        assert!(e.contains("garbage.bin") && e.contains("not a mesh file"), "{e}");
        let p = dir.path().join("short.glb");
        std::fs::write(&p, b"glTF").expect("written");
        let e = read_mesh(&p).expect_err("short").to_string();
        assert!(e.contains("short.glb") && e.contains("glb"), "{e}");
    }

    fn formats() -> impl Strategy<Value = MeshFormat> {
        prop::sample::select(MeshFormat::ALL.to_vec())
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

        /// Random bytes (with each format's magic in front half of the time) never panic.
        #[test]
        fn random_bytes_never_panic(
            format in formats(),
            magic in any::<bool>(),
            body in proptest::collection::vec(any::<u8>(), 0..600),
        ) {
            let mut bytes = Vec::new();
            if magic {
                bytes.extend_from_slice(match format {
                    MeshFormat::Ply => b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n".as_slice(),
                    MeshFormat::Glb => b"glTF\x02\0\0\0".as_slice(),
                    MeshFormat::Stl => &[0u8; 80],
                    MeshFormat::Obj => b"v 1 2 3\nf ".as_slice(),
                });
            }
            bytes.extend_from_slice(&body);
            let _ = decode(&bytes, format);
            let _ = detect_format(Path::new("x.bin"), &bytes);
        }

        /// Valid files cut short or with bytes overwritten never panic either.
        #[test]
        fn damaged_files_never_panic(
            format in formats(),
            normals in any::<bool>(),
            cut in any::<prop::sample::Index>(),
            edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..6),
        ) {
            let m = blob();
            let n = vertex_normals(&m);
            let mut bytes = encode(&m, normals.then_some(n.as_slice()), format);
            for (at, b) in edits {
                let i = at.index(bytes.len());
                bytes[i] = b;
            }
            bytes.truncate(cut.index(bytes.len() + 1));
            let _ = decode(&bytes, format);
        }
    }
}
