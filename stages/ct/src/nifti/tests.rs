//! Round trips and failures of the whole module: reading (every path), writing, parsing and converting.

use super::*;
use crate::volume::{Affine, IDENTITY, Volume};
use std::io::Write;

fn sample() -> Volume<i16> {
    let mut v = Volume::filled([4, 3, 2], IDENTITY, 0i16);
    for (n, x) in v.data.iter_mut().enumerate() {
        *x = n as i16 * 100 - 1000;
    }
    v.affine[0][0] = -0.75; // exactly representable in the f32 header
    v.affine[0][3] = 12.5;
    v
}

/// A single-file image: `h`'s bytes, padding (or an extension) up to vox_offset, then `data`.
fn image_bytes(h: &NiftiHeader, data: &[u8]) -> Vec<u8> {
    let mut b = h.to_bytes();
    b.resize(h.vox_offset as usize, 0);
    b.extend_from_slice(data);
    b
}

fn gz(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::new(1));
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

/// Stored bytes of `values` as datatype `dt`, in the given byte order.
pub(super) fn stored(dt: DataType, big: bool, values: &[f64]) -> Vec<u8> {
    let mut out = Vec::new();
    for &v in values {
        let mut b: Vec<u8> = match dt {
            DataType::U8 => vec![v as u8],
            DataType::I8 => vec![v as i8 as u8],
            DataType::I16 => (v as i16).to_le_bytes().to_vec(),
            DataType::U16 => (v as u16).to_le_bytes().to_vec(),
            DataType::I32 => (v as i32).to_le_bytes().to_vec(),
            DataType::U32 => (v as u32).to_le_bytes().to_vec(),
            DataType::I64 => (v as i64).to_le_bytes().to_vec(),
            DataType::U64 => (v as u64).to_le_bytes().to_vec(),
            DataType::F32 => (v as f32).to_le_bytes().to_vec(),
            DataType::F64 => v.to_le_bytes().to_vec(),
        };
        if big {
            b.reverse();
        }
        out.extend(b);
    }
    out
}

pub(super) const ALL: [DataType; 10] = [
    DataType::U8,
    DataType::I8,
    DataType::I16,
    DataType::U16,
    DataType::I32,
    DataType::U32,
    DataType::I64,
    DataType::U64,
    DataType::F32,
    DataType::F64,
];

#[test]
fn gz_and_plain_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["a.nii", "a.nii.gz"] {
        let p = dir.path().join(name);
        write(&p, &sample()).unwrap();
        let back = read(&p).unwrap().to_hu().unwrap();
        assert_eq!(back, sample());
        assert_eq!(read_hu(&p).unwrap(), sample());
    }
}

#[test]
fn every_datatype_version_and_byte_order_reads() {
    let dir = tempfile::tempdir().unwrap();
    let values: Vec<f64> = (0..24).map(|n| (n * 5) as f64).collect();
    for dt in ALL {
        for big in [false, true] {
            for version in [1u8, 2] {
                let mut h = NiftiHeader::for_volume([4, 3, 2], dt, &IDENTITY);
                h.big_endian = big;
                if version == 2 {
                    h.version = 2;
                    h.sizeof_hdr = 540;
                    h.magic = "n+2".into();
                    h.vox_offset = 544.0;
                }
                h.scl_slope = 2.0;
                h.scl_inter = -10.0;
                let bytes = image_bytes(&h, &stored(dt, big, &values));
                let p = dir.path().join(format!("{dt:?}-{big}-{version}.nii.gz"));
                std::fs::write(&p, gz(&bytes)).unwrap();
                let img = read(&p).unwrap();
                let got: Vec<f64> = img.scaled_values().collect();
                let want: Vec<f64> = values.iter().map(|v| v * 2.0 - 10.0).collect();
                assert_eq!(got, want, "{dt:?} big={big} v{version}");
                assert_eq!(read_hu(&p).unwrap(), img.to_hu().unwrap());
            }
        }
    }
}

#[test]
fn pairs_multi_member_gzip_and_extensions_read() {
    let dir = tempfile::tempdir().unwrap();
    let v = sample();
    let data: Vec<u8> = v.data.iter().flat_map(|x| x.to_le_bytes()).collect();
    // .hdr/.img, plain and gzipped
    let mut h = NiftiHeader::for_volume(v.dims, DataType::I16, &v.affine);
    h.magic = "ni1".into();
    h.vox_offset = 0.0;
    std::fs::write(dir.path().join("p.hdr"), h.to_bytes()).unwrap();
    std::fs::write(dir.path().join("p.img"), &data).unwrap();
    std::fs::write(dir.path().join("q.hdr.gz"), gz(&h.to_bytes())).unwrap();
    std::fs::write(dir.path().join("q.img.gz"), gz(&data)).unwrap();
    for name in ["p.hdr", "p.img", "q.hdr.gz", "q.img.gz"] {
        assert_eq!(read(&dir.path().join(name)).unwrap().to_hu().unwrap(), v, "{name}");
        assert_eq!(read_hu(&dir.path().join(name)).unwrap(), v, "{name}");
    }
    // extensions between header and data, and a gzip stream of several members
    let mut h = NiftiHeader::for_volume(v.dims, DataType::I16, &v.affine);
    h.vox_offset = 384.0;
    let mut bytes = h.to_bytes();
    bytes[348] = 1;
    bytes.extend_from_slice(&32i32.to_le_bytes());
    bytes.extend_from_slice(&6i32.to_le_bytes());
    bytes.resize(384, b'c');
    bytes.extend_from_slice(&data);
    let mut members = gz(&bytes[..100]);
    members.extend(gz(&bytes[100..300]));
    members.extend(gz(&bytes[300..]));
    let p = dir.path().join("ext.nii.gz");
    std::fs::write(&p, members).unwrap();
    let img = read(&p).unwrap();
    assert_eq!(img.extensions, vec![Extension { code: 6, size: 32 }]);
    assert_eq!(img.to_hu().unwrap(), v);
    assert_eq!(read_hu(&p).unwrap(), v);
}

/// Files large enough for the two-thread inflate (level 6: zlib-rs's level 1 writes one huge block),
/// in several datatypes: the same volume as the streaming path, converted in place.
#[test]
fn parallel_inflate_matches_the_streaming_path() {
    let dir = tempfile::tempdir().unwrap();
    let mut x = 99u32;
    let mut noise = || {
        x = x.wrapping_mul(1664525).wrapping_add(1013904223);
        (x >> 20) as f64 - 2048.0
    };
    let cases = [
        (DataType::I16, false, 1.0, [512, 512, 8]),
        (DataType::I16, true, 2.0, [256, 256, 24]),
        (DataType::F32, false, 0.5, [256, 256, 16]),
        (DataType::U8, false, 1.0, [512, 512, 12]),
    ];
    for (dt, big, slope, dims) in cases {
        let mut h = NiftiHeader::for_volume(dims, dt, &IDENTITY);
        h.big_endian = big;
        h.scl_slope = slope;
        h.scl_inter = if slope == 1.0 { 0.0 } else { -100.0 };
        let n = dims.iter().product::<usize>();
        let values: Vec<f64> = (0..n)
            .map(|k| if dt == DataType::U8 { (noise() as i64 & 255) as f64 } else { noise() + (k % 7) as f64 })
            .collect();
        let bytes = image_bytes(&h, &stored(dt, big, &values));
        let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::new(6));
        e.write_all(&bytes).unwrap();
        let p = dir.path().join(format!("{dt:?}-{big}.nii.gz"));
        std::fs::write(&p, e.finish().unwrap()).unwrap();
        let auto = read_hu(&p).unwrap();
        let fast = read_hu_with(&p, Inflate::TwoThreads).unwrap();
        assert_eq!(fast, auto, "{dt:?} big={big}");
        assert_eq!(fast, read_hu_streaming(&p).unwrap(), "{dt:?} big={big}");
        let img = read(&p).unwrap();
        assert_eq!(img.data, bytes[h.vox_offset as usize..], "{dt:?} big={big}");
        assert_eq!(fast, img.to_hu().unwrap());
    }
}

#[test]
fn unaligned_data_offsets_convert() {
    // vox_offset 357 puts f64 voxels across the streaming chunks' boundaries
    let mut h = NiftiHeader::for_volume([300, 300, 2], DataType::F64, &IDENTITY);
    h.vox_offset = 357.0;
    let values: Vec<f64> = (0..180_000).map(|n| (n % 3000) as f64 - 1000.4).collect();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("u.nii");
    std::fs::write(&p, image_bytes(&h, &stored(DataType::F64, false, &values))).unwrap();
    let hu = read_hu(&p).unwrap();
    assert_eq!(hu, read(&p).unwrap().to_hu().unwrap());
    assert_eq!(hu.data[1], -999);
}

/// KiTS19's files (after its April 2019 fix) store the axial axis first with an affine that says so:
/// `[[0, 0, -px, 0], [0, -px, 0, 0], [-slice, 0, 0, 0]]`, a permutation, not a diagonal. Reading it
/// as nibabel does and reorienting by the affine gives a RAS volume with the slices last.
#[test]
fn kits19_layout_reads_and_reorients_to_ras() {
    let a: Affine = [[0.0, 0.0, -0.78125, 0.0], [0.0, -0.78125, 0.0, 0.0], [-5.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    let mut v = Volume::filled([6, 4, 4], a, 0i16);
    for (n, x) in v.data.iter_mut().enumerate() {
        *x = n as i16;
    }
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("imaging.nii.gz");
    write(&p, &v).unwrap();
    let back = read_hu(&p).unwrap();
    assert_eq!(back.affine, a);
    assert_eq!(crate::orient::axcodes(&back.affine), "IPL");
    let ras = crate::orient::reorient(&back, crate::orient::reorientation_to_ras(&back.affine));
    assert_eq!(ras.dims, [4, 4, 6]);
    assert_eq!(crate::orient::axcodes(&ras.affine), "RAS");
    assert_eq!(ras.spacing(), [0.78125, 0.78125, 5.0]);
}

#[test]
fn writes_are_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.nii.gz"), dir.path().join("b.nii.gz"));
    write(&a, &sample()).unwrap();
    write(&b, &sample()).unwrap();
    assert_eq!(std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
}

/// Label maps of every stored type, both byte orders, with and without scaling, through a file: the
/// typed conversions give what the per-value definition gives, out-of-range and fractional values are
/// errors naming the voxel and its value, and inspect's statistics match the scaled values.
#[test]
fn label_maps_of_every_type_convert_and_bad_values_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let values: Vec<f64> = (0..24).map(|n| ((n * 5) % 128) as f64).collect();
    for dt in ALL {
        for big in [false, true] {
            for scaling in [None, Some((2.0, 1.0))] {
                let mut h = NiftiHeader::for_volume([4, 3, 2], dt, &IDENTITY);
                h.big_endian = big;
                if let Some((s, i)) = scaling {
                    h.scl_slope = s;
                    h.scl_inter = i;
                }
                let p = dir.path().join(format!("{dt:?}-{big}-{}.nii.gz", scaling.is_some()));
                std::fs::write(&p, gz(&image_bytes(&h, &stored(dt, big, &values)))).unwrap();
                let img = read(&p).unwrap();
                let scaled: Vec<f64> = img.scaled_values().collect();
                let stats = img.value_stats();
                assert_eq!(stats.sum, scaled.iter().sum::<f64>(), "{dt:?} big={big} {scaling:?}");
                assert_eq!(stats.max, scaled.iter().copied().reduce(f64::max));
                let labels = img.into_labels().unwrap();
                assert_eq!(labels.data, scaled.iter().map(|&v| v as u8).collect::<Vec<_>>(), "{dt:?} big={big}");
            }
        }
    }
    // Out of range (every type but u8 can say 300 or -1), and fractional.
    for (dt, v, says) in [(DataType::I16, 300.0, "300"), (DataType::I8, -1.0, "-1"), (DataType::F32, 2.5, "2.5")] {
        let mut bad = values.clone();
        bad[17] = v;
        let h = NiftiHeader::for_volume([4, 3, 2], dt, &IDENTITY);
        let img = parse(&image_bytes(&h, &stored(dt, false, &bad))).unwrap();
        assert_eq!(
            img.into_labels().unwrap_err(),
            format!("voxel 17 holds {says}: a label map needs whole values in 0..=255"),
            "{dt:?}"
        );
    }
}

#[test]
fn scaling_and_float_data_are_applied() {
    let mut h = NiftiHeader::for_volume([2, 1, 1], DataType::F32, &IDENTITY);
    h.scl_slope = 2.0;
    h.scl_inter = -1024.0;
    let mut bytes = h.to_bytes();
    bytes.extend_from_slice(&10.4f32.to_le_bytes());
    bytes.extend_from_slice(&f32::NAN.to_le_bytes());
    let img = parse(&bytes).unwrap();
    assert_eq!(img.to_hu().unwrap().data, vec![-1003, -1024]);
}

/// Writes `bytes` as `name`, reads it with both readers and returns the message, which must name
/// the file and agree between them.
fn failure(name: &str, bytes: &[u8]) -> String {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join(name);
    std::fs::write(&p, bytes).unwrap();
    let msg = read(&p).unwrap_err().to_string();
    assert_eq!(read_hu(&p).unwrap_err().to_string(), msg);
    for how in [Inflate::TwoThreads, Inflate::Streaming] {
        assert_eq!(read_hu_with(&p, how).unwrap_err().to_string(), msg, "{how:?}");
    }
    assert!(msg.starts_with(&p.display().to_string()), "{msg}");
    assert!(!msg.contains('\n'), "{msg}");
    msg
}

#[test]
fn broken_files_say_what_is_wrong() {
    let good = encode(&sample());
    // a larger, incompressible volume whose gzip stream can be cut inside the data
    let mut noisy = Volume::filled([64, 64, 8], IDENTITY, 0i16);
    let mut x = 12345u32;
    for v in noisy.data.iter_mut() {
        x = x.wrapping_mul(1664525).wrapping_add(1013904223);
        *v = (x >> 16) as i16;
    }
    let noisy_gz = gz(&encode(&noisy));
    let at = |at: usize, v: &[u8]| {
        let mut b = good.clone();
        b[at..at + v.len()].copy_from_slice(v);
        b
    };
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("empty.nii", vec![], "file is empty"),
        ("empty.nii.gz", vec![], "file is empty"),
        ("plain.nii.gz", good.clone(), "named .gz but is not gzip data"),
        ("trunc.nii.gz", noisy_gz[..noisy_gz.len() / 2].to_vec(), "gzip stream is corrupt or truncated after"),
        ("hdrcut.nii.gz", gz(&good[..200]), "gzip data ends inside the header: 200 decompressed bytes"),
        ("hdrtrunc.nii.gz", gz(&good)[..25].to_vec(), "truncated inside the header"),
        ("short.nii", good[..good.len() - 3].to_vec(), "data is short: 24 voxels of int16 need 48 bytes"),
        ("short.nii.gz", gz(&good[..good.len() - 3]), "data is short"),
        ("magic.nii", at(344, b"xx1"), "bad magic \"xx1\""),
        ("zero.nii", at(42, &0i16.to_le_bytes()), "dim[1] = 0: dimensions must be positive"),
        ("neg.nii", at(44, &(-3i16).to_le_bytes()), "dim[2] = -3: dimensions must be positive"),
        ("rank.nii", at(40, &8i16.to_le_bytes()), "dim[0] = 8: must be 1..=7"),
        ("rank0.nii", at(40, &0i16.to_le_bytes()), "dim[0] = 0"),
        ("sizeof.nii", at(0, &100i32.to_le_bytes()), "sizeof_hdr is 100"),
        ("type.nii", at(70, &77i16.to_le_bytes()), "unknown datatype code 77"),
        ("complex.nii", at(70, &1792i16.to_le_bytes()), "unsupported datatype complex128"),
        ("rgb.nii", at(70, &128i16.to_le_bytes()), "unsupported datatype RGB24"),
        ("offset.nii", at(108, &4000f32.to_le_bytes()), "vox_offset 4000 is past the end of the 400-byte file"),
        ("offset.nii.gz", gz(&at(108, &4000f32.to_le_bytes())), "vox_offset 4000 is past the end of the file's"),
        ("tiny.nii", good[..100].to_vec(), "shorter than a 348-byte NIfTI-1 header"),
    ];
    for (name, bytes, want) in cases {
        let msg = failure(name, &bytes);
        assert!(msg.contains(want), "{name}: {msg}");
    }
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.nii");
    assert!(read(&missing).unwrap_err().to_string().contains("cannot read"));
}

#[test]
fn lying_dims_are_errors_not_allocations() {
    // NIfTI-1: 32767³ int16 voxels (64 TiB); NIfTI-2: 2²⁰ × 2²⁰ × 2¹⁹ (2⁶⁰ bytes). Either file holds
    // 8 bytes of data; the compressed ones inflate to no more.
    for version in [1u8, 2] {
        let mut h = NiftiHeader::for_volume([1, 1, 1], DataType::I16, &IDENTITY);
        if version == 1 {
            h.dim[1..4].copy_from_slice(&[32767; 3]);
        } else {
            h.version = 2;
            h.sizeof_hdr = 540;
            h.magic = "n+2".into();
            h.vox_offset = 544.0;
            h.dim[1..4].copy_from_slice(&[1 << 20, 1 << 20, 1 << 19]);
        }
        let bytes = image_bytes(&h, &[0; 8]);
        let want = format!("data is short: {} voxels of int16 need {} bytes", h.voxel_count(), h.data_len());
        assert!(parse(&bytes).unwrap_err().contains(&want), "v{version}");
        for (name, file) in [("lie.nii", bytes.clone()), ("lie.nii.gz", gz(&bytes))] {
            let msg = failure(name, &file);
            assert!(msg.contains(&want), "v{version} {name}: {msg}");
        }
    }
}

#[test]
fn real_4d_is_rejected_and_singleton_time_accepted() {
    let mut h = NiftiHeader::for_volume([1, 1, 1], DataType::U8, &IDENTITY);
    h.dim[0] = 4;
    h.dim[4] = 2;
    let mut bytes = h.to_bytes();
    bytes.extend_from_slice(&[1, 2]);
    assert!(parse(&bytes).unwrap().dims3().unwrap_err().contains("2 volumes"));
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("four.nii");
    std::fs::write(&p, &bytes).unwrap();
    let msg = read_hu(&p).unwrap_err().to_string();
    assert!(msg.starts_with(&p.display().to_string()) && msg.contains("a 4D image with 2 volumes"), "{msg}");
    h.dim[4] = 1;
    let mut bytes = h.to_bytes();
    bytes.push(1);
    assert_eq!(parse(&bytes).unwrap().dims3().unwrap(), [1, 1, 1]);
}
