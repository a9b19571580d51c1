//! PyTorch parity: nnU-Net's PlainConvUNet with random weights (fixtures/make_parity.py) loaded into the
//! burn network gives the same logits on the same input, to 1e-4 relative L2.

use burn::prelude::*;
use std::path::Path;
use surgforge_segment::{Model, cpu_device};

fn read_tensor(bytes: &[u8], name: &str) -> (Vec<usize>, Vec<f32>) {
    // safetensors: u64 header length, JSON header, data.
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let t = &header[name];
    assert_eq!(t["dtype"], "F32", "{name}");
    let shape: Vec<usize> = t["shape"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
    let off: Vec<usize> = t["data_offsets"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
    let data = bytes[8 + n + off[0]..8 + n + off[1]]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    (shape, data)
}

#[test]
fn burn_matches_pytorch_plain_conv_unet() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/parity");
    let device = cpu_device();
    let model = Model::load(&dir, &device).expect("parity model loads");
    let io = std::fs::read(dir.join("io.safetensors")).expect("io fixture");
    let (xs, x) = read_tensor(&io, "input");
    let (ys, y) = read_tensor(&io, "output");
    let input = Tensor::<5>::from_data(TensorData::new(x, [xs[0], xs[1], xs[2], xs[3], xs[4]]), &device);
    let out = model.net.forward(input);
    assert_eq!(out.dims().to_vec(), ys);
    let got = out.into_data().try_into_vec::<f32>().unwrap();
    let num: f64 = got.iter().zip(&y).map(|(a, b)| (*a as f64 - *b as f64).powi(2)).sum();
    let den: f64 = y.iter().map(|b| (*b as f64).powi(2)).sum();
    let rel = (num / den).sqrt();
    eprintln!("relative L2 {rel:.3e} over {} logits", y.len());
    assert!(rel <= 1e-4, "relative L2 {rel}");
}
