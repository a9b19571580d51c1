//! PyTorch parity: nnU-Net's PlainConvUNet and ResidualEncoderUNet with random weights
//! (fixtures/make_parity.py, dynamic_network_architectures' own classes) loaded into the burn network
//! give the same logits on the same input, to 1e-4 relative L2 — through burn's operators and through
//! the CPU kernels (`surgforge_segment::cpu`) alike.

use burn::prelude::*;
use std::path::Path;
use surgforge_segment::cpu::{Activations, CpuUNet};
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

fn relative_l2(got: &[f32], want: &[f32]) -> f64 {
    assert_eq!(got.len(), want.len());
    let num: f64 = got.iter().zip(want).map(|(a, b)| (*a as f64 - *b as f64).powi(2)).sum();
    let den: f64 = want.iter().map(|b| (*b as f64).powi(2)).sum();
    (num / den).sqrt()
}

struct Fixture {
    model: Model,
    input_shape: Vec<usize>,
    input: Vec<f32>,
    output_shape: Vec<usize>,
    output: Vec<f32>,
}

fn fixture(name: &str) -> Fixture {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(name);
    let model = Model::load(&dir, &cpu_device()).expect("parity model loads");
    let io = std::fs::read(dir.join("io.safetensors")).expect("io fixture");
    let (input_shape, input) = read_tensor(&io, "input");
    let (output_shape, output) = read_tensor(&io, "output");
    Fixture { model, input_shape, input, output_shape, output }
}

fn burn_matches_pytorch(name: &str) {
    let f = fixture(name);
    let s = &f.input_shape;
    let input = Tensor::<5>::from_data(TensorData::new(f.input, [s[0], s[1], s[2], s[3], s[4]]), &f.model.device);
    let out = f.model.net.forward(input);
    assert_eq!(out.dims().to_vec(), f.output_shape);
    let rel = relative_l2(&out.into_data().try_into_vec::<f32>().unwrap(), &f.output);
    eprintln!("{name}, burn's operators: relative L2 {rel:.3e} over {} logits", f.output.len());
    assert!(rel <= 1e-4, "relative L2 {rel}");
}

fn cpu_kernels_match_pytorch(name: &str) {
    let f = fixture(name);
    let s = &f.input_shape;
    let cpu = CpuUNet::new(&f.model.net).expect("the CPU kernels cover the network");
    let out = cpu.forward(&Activations::new(f.input, s[0], s[1], [s[2], s[3], s[4]]));
    let shape = [out.batch, out.channels, out.dims[0], out.dims[1], out.dims[2]];
    assert_eq!(shape.to_vec(), f.output_shape);
    let rel = relative_l2(&out.data, &f.output);
    eprintln!("{name}, CPU kernels: relative L2 {rel:.3e} over {} logits", f.output.len());
    assert!(rel <= 1e-4, "relative L2 {rel}");
}

#[test]
fn burn_matches_pytorch_plain_conv_unet() {
    burn_matches_pytorch("parity");
}

#[test]
fn cpu_kernels_match_pytorch_plain_conv_unet() {
    cpu_kernels_match_pytorch("parity");
}

#[test]
fn burn_matches_pytorch_residual_encoder_unet() {
    let f = fixture("parity-resenc");
    assert!(f.model.net.encoder.stem.is_some(), "a residual encoder");
    burn_matches_pytorch("parity-resenc");
}

#[test]
fn cpu_kernels_match_pytorch_residual_encoder_unet() {
    cpu_kernels_match_pytorch("parity-resenc");
}
