//! The U-Net on the CPU (flex backend): one 1×1×96³ patch, and a sliding window over a 256×256×128 CT.
//!
//!     cargo bench -p surgforge-segment --bench unet
//!
//! The network is nnU-Net's 3d_fullres shape scaled down to what a CPU runs: 5 stages, features
//! 16-32-64-128-256, 3×3×3 kernels, stride 2. `SEGMENT_BENCH_FEATURES=32,64,128,256,320` selects
//! nnU-Net's own widths.

use burn::prelude::*;
use criterion::{Criterion, criterion_group, criterion_main};
use std::time::Duration;
use surgforge_segment::cpu::{Activations, CpuUNet};
use surgforge_segment::inference::{Kernels, WindowOptions, sliding_window};
use surgforge_segment::preprocess::Grid;
use surgforge_segment::{UNet, UNetConfig, cpu_device};

fn features() -> Vec<usize> {
    std::env::var("SEGMENT_BENCH_FEATURES")
        .ok()
        .map(|s| s.split(',').map(|v| v.trim().parse().expect("SEGMENT_BENCH_FEATURES")).collect())
        .unwrap_or_else(|| vec![16, 32, 64, 128, 256])
}

fn bench(c: &mut Criterion) {
    let device = cpu_device();
    let cfg = UNetConfig::plain_3d(1, 4, &features());
    let net = UNet::new(&cfg, &device);
    let cpu = CpuUNet::new(&net).expect("the CPU kernels cover PlainConvUNet");
    let mut g = c.benchmark_group("unet_cpu");
    g.sample_size(10).measurement_time(Duration::from_secs(20)).warm_up_time(Duration::from_secs(2));
    let data: Vec<f32> = (0..96 * 96 * 96).map(|v| ((v * 7919 % 1000) as f32) / 500.0 - 1.0).collect();
    g.bench_function("patch_1x1x96x96x96/burn_ops", |b| {
        b.iter(|| {
            let x = Tensor::<5>::from_data(TensorData::new(data.clone(), [1, 1, 96, 96, 96]), &device);
            net.forward(x).into_data()
        })
    });
    g.bench_function("patch_1x1x96x96x96/cpu_kernels", |b| {
        b.iter(|| cpu.forward(&Activations::new(data.clone(), 1, 1, [96, 96, 96])))
    });
    let image = Grid {
        dims: [128, 256, 256],
        data: (0..128 * 256 * 256).map(|v| ((v * 7919 % 1000) as f32) / 500.0 - 1.0).collect(),
    };
    g.sample_size(10).measurement_time(Duration::from_secs(60));
    for (name, kernels) in [("cpu_kernels", Kernels::Auto), ("burn_ops", Kernels::Burn)] {
        let opts = WindowOptions {
            patch: [96, 96, 96],
            overlap: 0.5,
            mirror_axes: vec![],
            batch_size: 1,
            kernels,
            half_accumulation: false,
        };
        g.bench_function(format!("sliding_window_256x256x128_overlap0.5/{name}"), |b| {
            b.iter(|| sliding_window(&net, &image, 4, &opts, &device))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
