//! A pretrained ViT checkpoint as the frame encoder: a random-weight timm VisionTransformer and a
//! Hugging Face ViTModel, under transformers 4.x's names (the Hub's files) and 5.x's
//! (tests/fixtures/make_vit_fixtures.py, made once with the real libraries)
//! give the same class-token features here as there, RGB checkpoints widened to RGB-D, other grids
//! resampled, and a checkpoint that does not fit names the tensor.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use surgforge_policy::model::Vit;
use surgforge_policy::{PolicyConfig, import_vit};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

fn config(image_size: usize, use_depth: bool) -> PolicyConfig {
    PolicyConfig::from_toml(&format!(
        "[network]\nimage_size = {image_size}\npatch_size = 8\nvit_dim = 32\nvit_depth = 2\nvit_heads = 4\n\
         vit_mlp_ratio = 2\nuse_depth = {use_depth}\n"
    ))
    .unwrap()
}

/// The fixture's tensor `name` as f32 values and its shape.
fn io(name: &str) -> (Vec<f32>, Vec<usize>) {
    let bytes = std::fs::read(fixture("vit_io.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let v = st.tensor(name).unwrap();
    let values = v.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    (values, v.shape().to_vec())
}

/// The fixture's input batch, with a zero depth channel when `use_depth`.
fn input(use_depth: bool, device: &Device) -> Tensor<4> {
    let (x, shape) = io("input");
    let x = Tensor::<4>::from_data(TensorData::new(x, [shape[0], shape[1], shape[2], shape[3]]), device);
    if use_depth { Tensor::cat(vec![x.clone(), x.slice([0..2, 0..1]).zeros_like()], 1) } else { x }
}

/// The largest difference relative to the largest reference value.
fn relative_error(ours: &[f32], want: &[f32]) -> f32 {
    assert_eq!(ours.len(), want.len());
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    ours.iter().zip(want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max) / scale
}

fn features(cfg: &PolicyConfig, checkpoint: &str) -> (Vec<f32>, surgforge_policy::VitImport) {
    let device = Device::flex();
    let mut vit = Vit::new(cfg, &device);
    let report = import_vit(&mut vit, &fixture(checkpoint), cfg, &device).unwrap();
    let out = vit.forward(input(cfg.network.use_depth, &device));
    (out.into_data().try_to_vec::<f32>().unwrap(), report)
}

#[test]
fn timm_checkpoint_gives_timms_features() {
    let (want, shape) = io("timm_features");
    assert_eq!(shape, vec![2, 32]);
    let (ours, report) = features(&config(32, false), "vit_timm.safetensors");
    assert_eq!((report.naming.as_str(), report.prefix.as_str()), ("timm", ""));
    assert!(report.adapted.is_empty(), "{:?}", report.adapted);
    // 4 embedding tensors, 12 per block, the final norm's 2.
    assert_eq!(report.tensors, 4 + 2 * 12 + 2);
    let err = relative_error(&ours, &want);
    assert!(err < 1e-4, "relative error {err}");
}

#[test]
fn transformers_checkpoint_under_a_prefix_gives_its_features() {
    let (want, _) = io("transformers_features");
    let (ours, report) = features(&config(32, false), "vit_transformers.safetensors");
    assert_eq!((report.naming.as_str(), report.prefix.as_str()), ("transformers", "vit."));
    assert_eq!(report.tensors, 4 + 2 * 16 + 2);
    let err = relative_error(&ours, &want);
    assert!(err < 1e-4, "relative error {err}");
}

#[test]
fn transformers_5_names_give_the_same_features() {
    let (want, _) = io("transformers_features");
    let (ours, report) = features(&config(32, false), "vit_transformers5.safetensors");
    assert_eq!((report.naming.as_str(), report.prefix.as_str()), ("transformers 5", ""));
    let err = relative_error(&ours, &want);
    assert!(err < 1e-4, "relative error {err}");
}

#[test]
fn rgb_checkpoint_widened_to_rgbd_sees_colour_as_before() {
    let (want, _) = io("timm_features");
    let (ours, report) = features(&config(32, true), "vit_timm.safetensors");
    assert_eq!(report.adapted.len(), 1);
    assert!(report.adapted[0].contains("RGB-D"), "{:?}", report.adapted);
    // The depth channel is zero here, so the widened filters see what timm saw.
    let err = relative_error(&ours, &want);
    assert!(err < 1e-4, "relative error {err}");
}

#[test]
fn another_grid_is_resampled() {
    let cfg = config(48, true);
    let device = Device::flex();
    let mut vit = Vit::new(&cfg, &device);
    let report = import_vit(&mut vit, &fixture("vit_timm.safetensors"), &cfg, &device).unwrap();
    assert!(
        report.adapted.iter().any(|a| a.contains("4 x 4 grid resampled bilinearly to 6 x 6")),
        "{:?}",
        report.adapted
    );
    assert_eq!(vit.pos_embed.val().dims(), [1, 37, 32]);
    let x = Tensor::<4>::random([1, 4, 48, 48], burn::tensor::Distribution::Normal(0.0, 1.0), &device);
    let out: Vec<f32> = vit.forward(x).into_data().try_to_vec().unwrap();
    assert!(out.iter().all(|v| v.is_finite()));
}

#[test]
fn checkpoints_that_do_not_fit_name_the_tensor_or_the_field() {
    let device = Device::flex();
    let try_import = |cfg: &PolicyConfig, file: &Path| {
        let mut vit = Vit::new(cfg, &device);
        import_vit(&mut vit, file, cfg, &device).unwrap_err().to_string()
    };
    let wide = PolicyConfig::from_toml(
        "[network]\nimage_size = 32\npatch_size = 8\nvit_dim = 64\nvit_depth = 2\nvit_heads = 4\nvit_mlp_ratio = 2\n",
    )
    .unwrap();
    let e = try_import(&wide, &fixture("vit_timm.safetensors"));
    assert!(e.contains("patch_embed.proj.weight") && e.contains("vit_timm.safetensors"), "{e}");
    let deep = PolicyConfig::from_toml(
        "[network]\nimage_size = 32\npatch_size = 8\nvit_dim = 32\nvit_depth = 3\nvit_heads = 4\nvit_mlp_ratio = 2\n",
    )
    .unwrap();
    let e = try_import(&deep, &fixture("vit_transformers.safetensors"));
    assert!(e.contains("2 transformer blocks") && e.contains("network.vit_depth"), "{e}");
    let mlp = PolicyConfig::from_toml(
        "[network]\nimage_size = 32\npatch_size = 8\nvit_dim = 32\nvit_depth = 2\nvit_heads = 4\nvit_mlp_ratio = 4\n",
    )
    .unwrap();
    let e = try_import(&mlp, &fixture("vit_timm.safetensors"));
    assert!(e.contains("blocks.0.mlp.fc1.weight"), "{e}");
    let e = try_import(&config(32, true), &fixture("vit_io.safetensors"));
    assert!(e.contains("no ViT (") && e.contains("patch_embed.proj.weight"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.safetensors");
    std::fs::write(&junk, b"\xff\xff\xff\xff\xff\xff\xff\x7fnot json").unwrap();
    let e = try_import(&config(32, true), &junk);
    assert!(e.contains("not a safetensors file") && e.contains("junk.safetensors"), "{e}");
}
