//! The U-Net's inference forward pass on the CPU, with convolution kernels of our own.
//!
//! burn 0.22.1's flex backend runs a 3×3×3 `Conv3d` as: copy the input to channels-last (a scalar
//! five-deep loop), gather im2col tiles of 512 output voxels with a bounds check per element, one
//! `gemm` per tile into a temporary, and a strided copy of that temporary into the output; an
//! `InstanceNorm` is a `group_norm` of several full passes and allocations. On this machine that made
//! the 3D U-Net 3.5× slower than PyTorch (stages/segment/README.md, "Speed").
//!
//! [`CpuUNet`] reads a [`UNet`]'s parameters once and runs the same layers on plain `f32` buffers in
//! burn's own `[batch, channels, D, H, W]` layout:
//! - convolution: im2col built row by row (each row of a tile is a `memcpy` of an input row, zeros at
//!   the borders, no per-element checks) straight into the layout `gemm` reads, and `gemm` writing into
//!   the output tensor in place; tiles hold whole output rows, sized to stay in the L2 cache, and run in
//!   parallel (few large tiles use `gemm`'s own threads instead); 1×1×1 convolutions skip im2col;
//! - instance norm + LeakyReLU: one fused in-place pass per channel after the mean and variance;
//! - transposed convolution (kernel = stride, nnU-Net's up-sampling): one `gemm` and a scatter;
//! - the final head only (deep-supervision heads are for training).
//!
//! Training and the GPU backends keep burn's operators; the result agrees with burn's forward pass
//! (tests below) and with PyTorch's (tests/parity.rs).

use crate::network::{ConvNormAct, UNet};
use burn::nn::PaddingConfig3d;
use burn::nn::conv::{Conv3d, ConvTranspose3d};
use burn::prelude::*;
use gemm::Parallelism;
use rayon::prelude::*;

/// Activations `[batch][channels][D][H][W]`, contiguous (burn's layout for a `Tensor<5>`).
#[derive(Debug, Clone, PartialEq)]
pub struct Activations {
    pub data: Vec<f32>,
    pub batch: usize,
    pub channels: usize,
    pub dims: [usize; 3],
}

impl Activations {
    pub fn new(data: Vec<f32>, batch: usize, channels: usize, dims: [usize; 3]) -> Self {
        assert_eq!(data.len(), batch * channels * dims.iter().product::<usize>(), "activation size");
        Activations { data, batch, channels, dims }
    }

    fn voxels(&self) -> usize {
        self.dims.iter().product()
    }

    /// The same voxels reversed along the spatial `axes` (0, 1, 2 = D, H, W).
    pub fn flipped(&self, axes: &[usize]) -> Activations {
        if axes.is_empty() {
            return self.clone();
        }
        let [d, h, w] = self.dims;
        let flip = |a: usize| axes.contains(&a);
        let mut out = vec![0.0f32; self.data.len()];
        out.par_chunks_mut(d * h * w).zip(self.data.par_chunks(d * h * w)).for_each(|(dst, src)| {
            for z in 0..d {
                let sz = if flip(0) { d - 1 - z } else { z };
                for y in 0..h {
                    let sy = if flip(1) { h - 1 - y } else { y };
                    let s = &src[(sz * h + sy) * w..][..w];
                    let o = &mut dst[(z * h + y) * w..][..w];
                    if flip(2) {
                        o.iter_mut().zip(s.iter().rev()).for_each(|(o, s)| *o = *s);
                    } else {
                        o.copy_from_slice(s);
                    }
                }
            }
        });
        Activations { data: out, ..*self }
    }
}

/// A raw output pointer shared by parallel jobs that write disjoint parts of one buffer.
#[derive(Clone, Copy)]
struct OutPtr(*mut f32);
unsafe impl Send for OutPtr {}
unsafe impl Sync for OutPtr {}
impl OutPtr {
    /// The element `offset` floats on (callers stay inside the buffer the pointer came from).
    fn at(self, offset: usize) -> *mut f32 {
        self.0.wrapping_add(offset)
    }
}

/// Floats of im2col per tile: 1 MiB, half of this machine's per-core L2.
const TILE_FLOATS: usize = 256 * 1024;

thread_local! {
    /// Each worker thread's im2col tile, kept between tiles and layers.
    static COL: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Activation buffers handed back and reused. A fresh buffer of tens of megabytes comes from `mmap`,
/// and the kernel faults and zeroes every 4 KiB page of it on first touch: 9 % of a forward pass when
/// each layer allocated its own output. Every buffer taken is overwritten whole by its taker.
#[derive(Debug, Default)]
struct Buffers(std::sync::Mutex<Vec<Vec<f32>>>);

impl Clone for Buffers {
    fn clone(&self) -> Self {
        Buffers::default()
    }
}

impl Buffers {
    /// A buffer of `len` floats (contents unspecified): the smallest held one that fits, or a new one.
    fn take(&self, len: usize) -> Vec<f32> {
        let mut held = self.0.lock().unwrap_or_else(|e| e.into_inner());
        let best = held.iter().enumerate().filter(|(_, v)| v.capacity() >= len).min_by_key(|(_, v)| v.capacity());
        let mut v = match best.map(|(i, _)| i) {
            Some(i) => held.swap_remove(i),
            None => Vec::new(),
        };
        drop(held);
        v.resize(len, 0.0);
        v
    }

    fn give(&self, v: Vec<f32>) {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).push(v);
    }
}

fn values<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>, String> {
    t.into_data().try_into_vec_as::<f32>().map_err(|e| format!("parameter data: {e:?}"))
}

/// `dst := lhs · rhs` (`m × k` times `k × n`, both row-major with the given row strides) into a
/// row-major destination with row stride `dst_rs`.
#[allow(clippy::too_many_arguments)]
fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_rs: usize,
    lhs: &[f32],
    lhs_strides: [usize; 2],
    rhs: &[f32],
    rhs_rs: usize,
    par: Parallelism,
) {
    debug_assert!(lhs.len() > (m - 1) * lhs_strides[0] + (k - 1) * lhs_strides[1]);
    debug_assert!(rhs.len() >= (k - 1) * rhs_rs + n);
    // SAFETY: the operands are slices at least as long as the strides reach (checked above in debug
    // builds, by construction in the callers); `dst` is a live buffer the caller owns for these rows.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            dst_rs as isize,
            false,
            lhs.as_ptr(),
            lhs_strides[1] as isize,
            lhs_strides[0] as isize,
            rhs.as_ptr(),
            1,
            rhs_rs as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            par,
        );
    }
}

/// One convolution (groups 1, dilation 1, zero padding).
#[derive(Debug, Clone)]
struct Conv {
    cin: usize,
    cout: usize,
    kernel: [usize; 3],
    stride: [usize; 3],
    pad: [usize; 3],
    /// `[cout][cin][kd][kh][kw]`: row-major `cout × (cin·kd·kh·kw)`, the im2col row order.
    weight: Vec<f32>,
    bias: Option<Vec<f32>>,
}

impl Conv {
    fn from_burn(c: &Conv3d) -> Result<Conv, String> {
        if c.groups != 1 || c.dilation != [1, 1, 1] {
            return Err(format!("grouped or dilated convolution (groups {}, dilation {:?})", c.groups, c.dilation));
        }
        let [cout, cin, kd, kh, kw] = c.weight.val().dims();
        let kernel = [kd, kh, kw];
        let pad = match c.padding.clone() {
            PaddingConfig3d::Explicit(a, b, d) => [a, b, d],
            PaddingConfig3d::Valid => [0, 0, 0],
            PaddingConfig3d::Same if c.stride == [1, 1, 1] && kernel.iter().all(|k| k % 2 == 1) => {
                kernel.map(|k| k / 2)
            }
            PaddingConfig3d::Same => return Err("'same' padding with a stride or an even kernel".into()),
        };
        Ok(Conv {
            cin,
            cout,
            kernel,
            stride: c.stride,
            pad,
            weight: values(c.weight.val())?,
            bias: c.bias.as_ref().map(|b| values(b.val())).transpose()?,
        })
    }

    fn out_dims(&self, dims: [usize; 3]) -> [usize; 3] {
        std::array::from_fn(|a| (dims[a] + 2 * self.pad[a] - self.kernel[a]) / self.stride[a] + 1)
    }

    fn forward(&self, x: &Activations, buffers: &Buffers) -> Activations {
        assert_eq!(x.channels, self.cin, "convolution input channels");
        let out = self.out_dims(x.dims);
        let n_out: usize = out.iter().product();
        let mut y = buffers.take(x.batch * self.cout * n_out);
        let ptr = OutPtr(y.as_mut_ptr());
        let threads = rayon::current_num_threads().max(1);
        if self.kernel == [1, 1, 1] && self.stride == [1, 1, 1] && self.pad == [0, 0, 0] {
            for b in 0..x.batch {
                let xb = &x.data[b * self.cin * n_out..][..self.cin * n_out];
                let dst = ptr.at(b * self.cout * n_out);
                matmul(
                    self.cout,
                    n_out,
                    self.cin,
                    dst,
                    n_out,
                    &self.weight,
                    [self.cin, 1],
                    xb,
                    n_out,
                    Parallelism::Rayon(threads),
                );
            }
        } else {
            let k = self.cin * self.kernel.iter().product::<usize>();
            let rows = out[0] * out[1];
            let rows_per_tile = (TILE_FLOATS / (k * out[2])).clamp(1, rows);
            let tiles = rows.div_ceil(rows_per_tile);
            let jobs = x.batch * tiles;
            let run = |job: usize, par: Parallelism| {
                let (b, t) = (job / tiles, job % tiles);
                let r0 = t * rows_per_tile;
                let r1 = (r0 + rows_per_tile).min(rows);
                let n = (r1 - r0) * out[2];
                // Taken out of the thread-local, not borrowed: a thread waiting inside a threaded
                // `gemm` may run another forward pass's tile meanwhile.
                let mut col = COL.take();
                if col.len() < k * n {
                    col.resize(k * n, 0.0);
                }
                self.im2col(x, b, r0..r1, out, &mut col[..k * n]);
                let dst = ptr.at(b * self.cout * n_out + r0 * out[2]);
                matmul(self.cout, n, k, dst, n_out, &self.weight, [k, 1], &col[..k * n], n, par);
                COL.set(col);
            };
            if jobs >= threads {
                (0..jobs).into_par_iter().for_each(|job| run(job, Parallelism::None));
            } else {
                (0..jobs).for_each(|job| run(job, Parallelism::Rayon(threads)));
            }
        }
        if let Some(bias) = &self.bias {
            y.par_chunks_mut(n_out).enumerate().for_each(|(i, plane)| {
                let v = bias[i % self.cout];
                plane.iter_mut().for_each(|p| *p += v);
            });
        }
        Activations { data: y, batch: x.batch, channels: self.cout, dims: out }
    }

    /// The im2col matrix of output rows `rows` (row = one (d, h) pair of the output, `out[2]` voxels)
    /// of batch item `b`: `col[(ci·kd + z)·kh·kw + y·kw + x][voxel]`, zeros where the kernel leaves the
    /// input.
    fn im2col(&self, x: &Activations, b: usize, rows: std::ops::Range<usize>, out: [usize; 3], col: &mut [f32]) {
        let [d, h, w] = x.dims;
        let [kd, kh, kw] = self.kernel;
        let [sd, sh, sw] = self.stride;
        let [pd, ph, pw] = self.pad;
        let ow = out[2];
        let n = rows.len() * ow;
        let volume = d * h * w;
        let xb = &x.data[b * self.cin * volume..][..self.cin * volume];
        let mut row = 0;
        for ci in 0..self.cin {
            let xc = &xb[ci * volume..][..volume];
            for z in 0..kd {
                for y in 0..kh {
                    for t in 0..kw {
                        let dst = &mut col[row * n..][..n];
                        row += 1;
                        // Output columns whose input column o·sw + t − pw lies in [0, w).
                        let lo = pw.saturating_sub(t).div_ceil(sw).min(ow);
                        let hi = if w + pw > t { ((w + pw - t - 1) / sw + 1).min(ow) } else { 0 }.max(lo);
                        for (i, r) in rows.clone().enumerate() {
                            let seg = &mut dst[i * ow..][..ow];
                            let (od, oh) = (r / out[1], r % out[1]);
                            let (id, ih) = (od * sd + z, oh * sh + y);
                            if id < pd || id - pd >= d || ih < ph || ih - ph >= h {
                                seg.fill(0.0);
                                continue;
                            }
                            let src = &xc[((id - pd) * h + ih - ph) * w..][..w];
                            seg[..lo].fill(0.0);
                            seg[hi..].fill(0.0);
                            if lo == hi {
                                // The padding is wider than the input: this kernel column sees none of it.
                            } else if sw == 1 {
                                seg[lo..hi].copy_from_slice(&src[lo + t - pw..hi + t - pw]);
                            } else {
                                for (o, v) in seg[lo..hi].iter_mut().enumerate() {
                                    *v = src[(lo + o) * sw + t - pw];
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

/// conv → instance norm → LeakyReLU (a `slope` of 1 leaves the LeakyReLU out).
#[derive(Debug, Clone)]
struct Block {
    conv: Conv,
    gamma: Vec<f32>,
    beta: Vec<f32>,
    eps: f64,
    slope: f32,
}

impl Block {
    fn from_burn(b: &ConvNormAct) -> Result<Block, String> {
        let conv = Conv::from_burn(&b.conv)?;
        let c = conv.cout;
        let gamma = match &b.norm.gamma {
            Some(g) => values(g.val())?,
            None => vec![1.0; c],
        };
        let beta = match &b.norm.beta {
            Some(v) => values(v.val())?,
            None => vec![0.0; c],
        };
        let slope = if b.activation { b.negative_slope as f32 } else { 1.0 };
        Ok(Block { conv, gamma, beta, eps: b.norm.epsilon, slope })
    }

    fn forward(&self, x: &Activations, buffers: &Buffers) -> Activations {
        let mut y = self.conv.forward(x, buffers);
        let v = y.voxels();
        let c = y.channels;
        y.data.par_chunks_mut(v).enumerate().for_each(|(i, plane)| {
            let ch = i % c;
            let sum: f64 = plane.chunks(1024).map(|s| s.iter().sum::<f32>() as f64).sum();
            let mean = sum / v as f64;
            let m = mean as f32;
            let ss: f64 = plane.chunks(1024).map(|s| s.iter().map(|&p| (p - m) * (p - m)).sum::<f32>() as f64).sum();
            let inv = 1.0 / (ss / v as f64 + self.eps).sqrt();
            let scale = (inv * self.gamma[ch] as f64) as f32;
            let (beta, slope) = (self.beta[ch], self.slope);
            plane.iter_mut().for_each(|p| {
                // (p − mean)·scale, not p·scale − mean·scale: a near-constant channel (scale up to
                // 1/√eps) would lose the difference to cancellation.
                let n = (*p - m) * scale + beta;
                *p = if n >= 0.0 { n } else { n * slope };
            });
        });
        y
    }
}

/// A residual block (`BasicBlockD`): `LeakyReLU(conv2(conv1(x)) + projection(pool(x)))`.
#[derive(Debug, Clone)]
struct Residual {
    conv1: Block,
    conv2: Block,
    pool: [usize; 3],
    projection: Option<Block>,
    slope: f32,
}

impl Residual {
    fn from_burn(b: &crate::network::ResidualBlock) -> Result<Residual, String> {
        Ok(Residual {
            conv1: Block::from_burn(&b.conv1)?,
            conv2: Block::from_burn(&b.conv2)?,
            pool: b.pool,
            projection: b.skip.first().map(Block::from_burn).transpose()?,
            slope: b.negative_slope as f32,
        })
    }

    fn forward(&self, x: &Activations, buffers: &Buffers) -> Activations {
        let inner = self.conv1.forward(x, buffers);
        let mut y = self.conv2.forward(&inner, buffers);
        buffers.give(inner.data);
        let pooled = (self.pool != [1, 1, 1]).then(|| avg_pool(x, self.pool, buffers));
        let projected = self.projection.as_ref().map(|p| p.forward(pooled.as_ref().unwrap_or(x), buffers));
        let residual = projected.as_ref().or(pooled.as_ref()).unwrap_or(x);
        assert_eq!(residual.data.len(), y.data.len(), "residual shape");
        let slope = self.slope;
        y.data.par_chunks_mut(1 << 14).zip(residual.data.par_chunks(1 << 14)).for_each(|(o, r)| {
            for (o, r) in o.iter_mut().zip(r) {
                let v = *o + r;
                *o = if v >= 0.0 { v } else { v * slope };
            }
        });
        for a in [pooled, projected].into_iter().flatten() {
            buffers.give(a.data);
        }
        y
    }
}

/// Average pooling with kernel = stride (a rest beyond whole windows dropped, as PyTorch's).
fn avg_pool(x: &Activations, k: [usize; 3], buffers: &Buffers) -> Activations {
    let [d, h, w] = x.dims;
    let o = [d / k[0], h / k[1], w / k[2]];
    let n_out = o[0] * o[1] * o[2];
    let mut y = buffers.take(x.batch * x.channels * n_out);
    let scale = 1.0 / (k[0] * k[1] * k[2]) as f32;
    y.par_chunks_mut(n_out).zip(x.data.par_chunks(d * h * w)).for_each(|(dst, src)| {
        dst.fill(0.0);
        for z in 0..o[0] * k[0] {
            for yy in 0..o[1] * k[1] {
                let row = &src[(z * h + yy) * w..][..o[2] * k[2]];
                let out = &mut dst[((z / k[0]) * o[1] + yy / k[1]) * o[2]..][..o[2]];
                for (i, win) in row.chunks_exact(k[2]).enumerate() {
                    out[i] += win.iter().sum::<f32>();
                }
            }
        }
        dst.iter_mut().for_each(|v| *v *= scale);
    });
    Activations { data: y, batch: x.batch, channels: x.channels, dims: o }
}

/// An encoder stage's layers.
#[derive(Debug, Clone)]
enum Layer {
    Plain(Block),
    Residual(Box<Residual>),
}

impl Layer {
    fn forward(&self, x: &Activations, buffers: &Buffers) -> Activations {
        match self {
            Layer::Plain(b) => b.forward(x, buffers),
            Layer::Residual(r) => r.forward(x, buffers),
        }
    }
}

/// Transposed convolution with kernel = stride and no padding: every input voxel spreads onto its
/// own `kernel` block of the output.
#[derive(Debug, Clone)]
struct Up {
    cin: usize,
    cout: usize,
    kernel: [usize; 3],
    /// `[cin][cout][kd][kh][kw]` (PyTorch's and burn's layout).
    weight: Vec<f32>,
    bias: Option<Vec<f32>>,
}

impl Up {
    fn from_burn(t: &ConvTranspose3d) -> Result<Up, String> {
        if t.stride != t.kernel_size
            || t.padding != [0, 0, 0]
            || t.padding_out != [0, 0, 0]
            || t.dilation != [1, 1, 1]
            || t.groups != 1
        {
            return Err(format!(
                "transposed convolution other than kernel = stride without padding (kernel {:?}, stride {:?})",
                t.kernel_size, t.stride
            ));
        }
        let [cin, cout, ..] = t.weight.val().dims();
        Ok(Up {
            cin,
            cout,
            kernel: t.kernel_size,
            weight: values(t.weight.val())?,
            bias: t.bias.as_ref().map(|b| values(b.val())).transpose()?,
        })
    }

    fn forward(&self, x: &Activations, buffers: &Buffers) -> Activations {
        assert_eq!(x.channels, self.cin, "transposed convolution input channels");
        let [d, h, w] = x.dims;
        let [kd, kh, kw] = self.kernel;
        let kvol = kd * kh * kw;
        let n_in = d * h * w;
        let out = [d * kd, h * kh, w * kw];
        let n_out = n_in * kvol;
        let threads = rayon::current_num_threads().max(1);
        let mut y = buffers.take(x.batch * self.cout * n_out);
        let mut z = buffers.take(self.cout * kvol * n_in);
        for b in 0..x.batch {
            let xb = &x.data[b * self.cin * n_in..][..self.cin * n_in];
            // z[(co, kernel offset)][input voxel] = Σ_ci w[ci][co][offset] · x[ci][voxel]
            let rows = self.cout * kvol;
            matmul(
                rows,
                n_in,
                self.cin,
                z.as_mut_ptr(),
                n_in,
                &self.weight,
                [1, rows],
                xb,
                n_in,
                Parallelism::Rayon(threads),
            );
            let yb = &mut y[b * self.cout * n_out..][..self.cout * n_out];
            yb.par_chunks_mut(n_out).enumerate().for_each(|(co, plane)| {
                let bias = self.bias.as_ref().map_or(0.0, |v| v[co]);
                for a in 0..kd {
                    for e in 0..kh {
                        for f in 0..kw {
                            let src = &z[(co * kvol + (a * kh + e) * kw + f) * n_in..][..n_in];
                            for zz in 0..d {
                                for yy in 0..h {
                                    let s = &src[(zz * h + yy) * w..][..w];
                                    let o = ((zz * kd + a) * out[1] + yy * kh + e) * out[2] + f;
                                    for (i, v) in s.iter().enumerate() {
                                        plane[o + i * kw] = v + bias;
                                    }
                                }
                            }
                        }
                    }
                }
            });
        }
        buffers.give(z);
        Activations { data: y, batch: x.batch, channels: self.cout, dims: out }
    }
}

/// `[a, b]` along the channels, per batch item (the decoder's skip concatenation).
fn concat(a: &Activations, b: &Activations, buffers: &Buffers) -> Activations {
    assert_eq!((a.batch, a.dims), (b.batch, b.dims), "skip concatenation shapes");
    let v = a.voxels();
    let (ca, cb) = (a.channels * v, b.channels * v);
    let mut data = buffers.take(a.data.len() + b.data.len());
    for (i, item) in data.chunks_mut(ca + cb).enumerate() {
        item[..ca].copy_from_slice(&a.data[i * ca..][..ca]);
        item[ca..].copy_from_slice(&b.data[i * cb..][..cb]);
    }
    Activations { data, batch: a.batch, channels: a.channels + b.channels, dims: a.dims }
}

/// A [`UNet`]'s inference forward pass on the CPU (see the module documentation).
#[derive(Debug, Clone)]
pub struct CpuUNet {
    /// Per encoder stage; the residual encoder's stem leads stage 0 (its output is no skip).
    encoder: Vec<Vec<Layer>>,
    up: Vec<Up>,
    decoder: Vec<Vec<Layer>>,
    head: Conv,
    buffers: Buffers,
}

impl CpuUNet {
    /// Reads `net`'s parameters. Fails (and the caller keeps burn's operators) for layers outside what
    /// nnU-Net's `PlainConvUNet` and `ResidualEncoderUNet` use: grouped or dilated convolutions, other
    /// transposed convolutions.
    pub fn new(net: &UNet) -> Result<CpuUNet, String> {
        let plain = |s: &[ConvNormAct]| s.iter().map(|c| Block::from_burn(c).map(Layer::Plain)).collect::<Vec<_>>();
        let stem = net.encoder.stem.as_ref().map(|s| plain(&s.convs)).unwrap_or_default();
        let encoder = net
            .encoder
            .stages
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let res = s.blocks.iter().map(|b| Residual::from_burn(b).map(|r| Layer::Residual(Box::new(r))));
                let lead = if i == 0 { stem.clone() } else { Vec::new() };
                lead.into_iter().chain(plain(&s.convs)).chain(res).collect::<Result<Vec<_>, _>>()
            })
            .collect::<Result<Vec<_>, _>>()?;
        if encoder.iter().any(|s| s.is_empty()) {
            return Err("an encoder stage without layers".into());
        }
        let decoder =
            net.decoder.stages.iter().map(|s| plain(&s.convs).into_iter().collect()).collect::<Result<Vec<_>, _>>()?;
        let up = net.decoder.transpconvs.iter().map(Up::from_burn).collect::<Result<Vec<_>, _>>()?;
        let head = net.decoder.seg_layers.last().ok_or("a network without a segmentation head")?;
        Ok(CpuUNet { encoder, up, decoder, head: Conv::from_burn(head)?, buffers: Buffers::default() })
    }

    /// Logits `[batch, classes, D, H, W]` at full resolution, as [`UNet::forward`]. Intermediate
    /// buffers are kept for the next call (a sliding window runs the same shapes again and again).
    pub fn forward(&self, x: &Activations) -> Activations {
        let buffers = &self.buffers;
        let run = |layers: &[Layer], x: &Activations| {
            let mut y = layers[0].forward(x, buffers);
            for l in &layers[1..] {
                let next = l.forward(&y, buffers);
                buffers.give(std::mem::replace(&mut y, next).data);
            }
            y
        };
        let mut skips = Vec::with_capacity(self.encoder.len());
        let mut low = run(&self.encoder[0], x);
        for stage in &self.encoder[1..] {
            let next = run(stage, &low);
            skips.push(std::mem::replace(&mut low, next));
        }
        for (up, stage) in self.up.iter().zip(&self.decoder) {
            let skip = skips.pop().expect("one skip per decoder stage");
            let upsampled = up.forward(&low, buffers);
            buffers.give(std::mem::replace(&mut low, upsampled).data);
            let joined = concat(&low, &skip, buffers);
            buffers.give(skip.data);
            buffers.give(std::mem::replace(&mut low, run(stage, &joined)).data);
            buffers.give(joined.data);
        }
        // The logits leave with the caller: allocated at their own size, not a pooled buffer that
        // fits (which would be a full-resolution one, gone from the pool on every call).
        let logits = self.head.forward(&low, &Buffers::default());
        buffers.give(low.data);
        logits
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::architecture::UNetConfig;

    fn burn_forward(net: &UNet, x: &Activations, device: &Device) -> Vec<f32> {
        let [d, h, w] = x.dims;
        let t = Tensor::<5>::from_data(TensorData::new(x.data.clone(), [x.batch, x.channels, d, h, w]), device);
        net.forward(t).into_data().try_into_vec::<f32>().unwrap()
    }

    fn input(batch: usize, dims: [usize; 3], seed: u64) -> Activations {
        let mut rng = crate::augment::Rng(seed);
        let n = batch * dims.iter().product::<usize>();
        Activations::new((0..n).map(|_| rng.range(-1.0, 1.0) as f32).collect(), batch, 1, dims)
    }

    fn relative_l2(a: &[f32], b: &[f32]) -> f64 {
        assert_eq!(a.len(), b.len());
        let num: f64 = a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum();
        let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
        (num / den).sqrt()
    }

    /// Runs `cfg`'s freshly initialised network on `x` both ways; asserts they agree, returns ours.
    fn agrees_with_burn(cfg: &UNetConfig, x: &Activations) -> Activations {
        let device = Device::flex();
        let net = UNet::new(cfg, &device);
        let got = CpuUNet::new(&net).unwrap().forward(x);
        let rel = relative_l2(&got.data, &burn_forward(&net, x, &device));
        assert!(rel < 1e-5, "relative L2 {rel}");
        got
    }

    #[test]
    fn the_cpu_kernels_agree_with_burn_on_an_anisotropic_3d_net_with_biases() {
        let mut cfg = UNetConfig::plain_3d(1, 3, &[4, 8, 12]);
        cfg.strides = vec![[1, 1, 1], [1, 2, 2], [2, 2, 2]];
        cfg.kernel_sizes = vec![[1, 3, 3], [3, 3, 3], [3, 3, 3]];
        cfg.conv_bias = true;
        let got = agrees_with_burn(&cfg, &input(2, [4, 12, 20], 7));
        assert_eq!((got.batch, got.channels, got.dims), (2, 3, [4, 12, 20]));
    }

    #[test]
    fn the_cpu_kernels_agree_with_burn_on_the_slice_wise_net() {
        agrees_with_burn(&UNetConfig::plain_2d(1, 4, &[4, 8, 16]), &input(3, [1, 16, 24], 11));
    }

    #[test]
    fn big_tiles_and_odd_sizes_take_the_threaded_gemm_path_and_still_agree() {
        // One batch item and a wide first layer: fewer im2col tiles than threads for the deep stages.
        let mut cfg = UNetConfig::plain_3d(1, 2, &[8, 96]);
        cfg.strides = vec![[1, 1, 1], [2, 2, 2]];
        agrees_with_burn(&cfg, &input(1, [6, 10, 14], 3));
    }

    #[test]
    fn the_cpu_kernels_agree_with_burn_on_residual_encoders() {
        // Every kind of skip: identity (stage 0 after the stem), pooled and projected (stage 1),
        // pooled only (stage 2: the features stay), anisotropic strides, batch 2.
        let mut cfg = UNetConfig::residual_3d(1, 3, &[4, 8, 8]);
        cfg.strides = vec![[1, 1, 1], [1, 2, 2], [2, 2, 2]];
        cfg.kernel_sizes = vec![[1, 3, 3], [3, 3, 3], [3, 3, 3]];
        cfg.n_blocks_per_stage = Some(vec![1, 2, 3]);
        assert!(cfg.validate().is_ok());
        let got = agrees_with_burn(&cfg, &input(2, [4, 8, 12], 5));
        assert_eq!((got.batch, got.channels, got.dims), (2, 3, [4, 8, 12]));
        let net = UNet::new(&cfg, &Device::flex());
        assert!(net.encoder.stem.is_some());
        let skips: Vec<(usize, [usize; 3])> =
            net.encoder.stages.iter().map(|s| (s.blocks[0].skip.len(), s.blocks[0].pool)).collect();
        assert_eq!(skips, vec![(0, [1, 1, 1]), (1, [1, 2, 2]), (0, [2, 2, 2])]);
        // A stride that leaves a rest is dropped by the pooling, as PyTorch drops it.
        let x = Activations::new((0..2 * 5 * 3).map(|v| v as f32).collect(), 1, 2, [1, 5, 3]);
        let p = avg_pool(&x, [1, 2, 2], &Buffers::default());
        assert_eq!((p.dims, p.data.clone()), ([1, 2, 1], vec![2.0, 8.0, 17.0, 23.0]));
        let t = Tensor::<5>::from_data(TensorData::new(x.data.clone(), [1, 2, 1, 5, 3]), &Device::flex());
        let b: Vec<f32> = crate::network::avg_pool(t, [1, 2, 2]).into_data().try_into_vec().unwrap();
        assert_eq!(b, p.data);
    }

    #[test]
    fn padding_wider_than_the_input_agrees_with_burn() {
        // 5×5 kernels (padding 2) on a stage whose width is 1.
        let mut cfg = UNetConfig::plain_2d(1, 2, &[4, 8]);
        cfg.kernel_sizes = vec![[1, 5, 5], [1, 5, 5]];
        agrees_with_burn(&cfg, &input(2, [1, 6, 2], 13));
    }

    #[test]
    fn flips_reverse_the_chosen_axes_only() {
        let x = Activations::new((0..2 * 2 * 3 * 4).map(|v| v as f32).collect(), 2, 1, [2, 3, 4]);
        assert_eq!(x.flipped(&[]), x);
        let f = x.flipped(&[0, 2]);
        // voxel (z, y, x) of item 1 comes from (1 - z, y, 3 - x)
        assert_eq!(f.data[24 + 4], x.data[24 + (3 + 1) * 4 + 3]); // (0, 1, 0) of item 1 ← (1, 1, 3)
        assert_eq!(f.flipped(&[0, 2]), x);
    }
}
