//! The training engine's CPU kernels: convolution (im2col + GEMM), batch norm with ReLU,
//! upsampling, each with its backward pass, on plain `f32` buffers in NCHW order.
//!
//! # Why hand-written kernels
//!
//! The flex backend's autodiff computes a convolution's weight gradient as a convolution whose
//! kernel is the whole output gradient (60×80 for the first stages) and materialises every
//! transposition it needs; on two cores a training step of this small network took 280–350 ms,
//! of which the 3×3 convolutions' backward passes were 120 ms and element-wise work about 100
//! ms. Here every image of the batch is one rayon task doing its own im2col and single-threaded
//! GEMMs (no synchronisation inside a layer), batch norm and ReLU are one fused pass each way,
//! and nothing is transposed. Reductions over the batch (weight gradients, batch-norm
//! statistics) are summed image by image in index order, so the result does not depend on the
//! number of threads.

use rayon::prelude::*;
use std::mem::MaybeUninit;

/// A batch of feature maps, `[b, c, h, w]` in row-major order.
#[derive(Debug, Clone, PartialEq)]
pub struct Maps {
    pub data: Vec<f32>,
    pub b: usize,
    pub c: usize,
    pub h: usize,
    pub w: usize,
}

impl Maps {
    pub fn zeros(b: usize, c: usize, h: usize, w: usize) -> Self {
        Self {
            data: vec![0.0; b * c * h * w],
            b,
            c,
            h,
            w,
        }
    }

    pub fn new(data: Vec<f32>, b: usize, c: usize, h: usize, w: usize) -> Self {
        assert_eq!(data.len(), b * c * h * w, "maps of the wrong size");
        Self { data, b, c, h, w }
    }

    /// Elements of one image.
    pub fn image_len(&self) -> usize {
        self.c * self.h * self.w
    }

    /// Element-wise sum of two maps of the same shape.
    pub fn add(&self, other: &Maps) -> Maps {
        assert_eq!(
            self.shape(),
            other.shape(),
            "adding maps of different shapes"
        );
        let data = self
            .data
            .par_iter()
            .zip(&other.data)
            .map(|(a, b)| a + b)
            .collect();
        Maps::new(data, self.b, self.c, self.h, self.w)
    }

    /// `self += other`, element by element: [`Self::add`] without a new buffer.
    pub fn add_assign(&mut self, other: &Maps) {
        assert_eq!(
            self.shape(),
            other.shape(),
            "adding maps of different shapes"
        );
        self.data
            .par_iter_mut()
            .zip(&other.data)
            .for_each(|(a, b)| *a += b);
    }

    pub fn shape(&self) -> [usize; 4] {
        [self.b, self.c, self.h, self.w]
    }
}

/// `dst[m×n] = lhs[m×k] · rhs[k×n]`, every operand given by its row and column strides.
///
/// The strides are checked against the slices' lengths before the GEMM runs, so no call can
/// read or write outside them.
#[allow(clippy::too_many_arguments)]
fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    lhs: &[f32],
    lhs_strides: (usize, usize),
    rhs: &[f32],
    rhs_strides: (usize, usize),
) {
    // SAFETY: an initialised `f32` is a valid `MaybeUninit<f32>`, and `matmul_into` only
    // writes initialised values.
    let dst = unsafe { &mut *(dst as *mut [f32] as *mut [MaybeUninit<f32>]) };
    matmul_into(m, n, k, dst, lhs, lhs_strides, rhs, rhs_strides);
}

/// [`matmul`] into a destination that need not be initialised: the product overwrites
/// `dst[..m·n]` without reading it (the GEMM's `alpha` is 0 and it is told not to read `dst`),
/// so output buffers are not zeroed first only to be overwritten. Every one of the `m·n`
/// elements is written.
#[allow(clippy::too_many_arguments)]
fn matmul_into(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [MaybeUninit<f32>],
    lhs: &[f32],
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: &[f32],
    (rhs_rs, rhs_cs): (usize, usize),
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(dst.len() >= m * n, "matmul: destination too small");
    if k == 0 {
        dst[..m * n].fill(MaybeUninit::new(0.0));
        return;
    }
    assert!(
        (m - 1) * lhs_rs + (k - 1) * lhs_cs < lhs.len(),
        "matmul: left operand too small"
    );
    assert!(
        (k - 1) * rhs_rs + (n - 1) * rhs_cs < rhs.len(),
        "matmul: right operand too small"
    );
    // SAFETY: the asserts above bound every index the GEMM touches: dst is m×n row-major,
    // lhs and rhs are read at i·rs + j·cs for i, j below their extents. With `read_dst`
    // false the GEMM stores into dst without loading it, so its contents may be uninitialised.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr().cast::<f32>(),
            1,
            n as isize,
            false,
            lhs.as_ptr(),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr(),
            rhs_cs as isize,
            rhs_rs as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// A buffer of `len` values, each written once by `fill` before anything reads it: saves the
/// zeroing pass of `vec![0.0; len]` over output buffers that are overwritten whole anyway (a
/// step's forward pass writes some thirty of them, 1–4 MB each).
///
/// # Safety
///
/// `fill` must write every element of the slice it is given.
unsafe fn written(len: usize, fill: impl FnOnce(&mut [MaybeUninit<f32>])) -> Vec<f32> {
    let mut v: Vec<f32> = Vec::with_capacity(len);
    fill(&mut v.spare_capacity_mut()[..len]);
    // SAFETY: the caller's `fill` initialised all `len` elements.
    unsafe { v.set_len(len) };
    v
}

/// A slice of `MaybeUninit` viewed as the values it holds.
///
/// # Safety
///
/// Every element must have been written.
unsafe fn assume_written(v: &mut [MaybeUninit<f32>]) -> &mut [f32] {
    // SAFETY: the caller guarantees every element is initialised; the layouts are the same.
    unsafe { &mut *(v as *mut [MaybeUninit<f32>] as *mut [f32]) }
}

/// A convolution's shape: square kernel of side `k` (1 or 3), stride, dilation, and the
/// symmetric zero padding `dilation · (k − 1) / 2` that keeps stride-1 maps their size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvShape {
    pub cin: usize,
    pub cout: usize,
    pub k: usize,
    pub stride: usize,
    pub dilation: usize,
}

impl ConvShape {
    fn pad(&self) -> usize {
        self.dilation * (self.k - 1) / 2
    }

    /// Output height and width for an `h × w` input.
    pub fn out_size(&self, h: usize, w: usize) -> (usize, usize) {
        let span = self.dilation * (self.k - 1);
        let o = |v: usize| (v + 2 * self.pad() - span - 1) / self.stride + 1;
        (o(h), o(w))
    }

    /// Length of the weight tensor `[cout, cin, k, k]`.
    pub fn weight_len(&self) -> usize {
        self.cout * self.cin * self.k * self.k
    }

    fn is_pointwise(&self) -> bool {
        self.k == 1 && self.stride == 1
    }
}

/// Along one axis, for one kernel tap: the first input coordinate read and the range of
/// output coordinates whose input is inside the image (the rest read the zero padding).
fn tap_range(s: &ConvShape, tap: usize, input: usize, output: usize) -> (isize, usize, usize) {
    let first = (tap * s.dilation) as isize - s.pad() as isize;
    let at = |o: usize| first + (o * s.stride) as isize;
    let lo = (0..output).find(|&o| at(o) >= 0).unwrap_or(output);
    let hi = (lo..output)
        .find(|&o| at(o) >= input as isize)
        .unwrap_or(output);
    (first, lo, hi)
}

/// Unfolds one image `[cin, h, w]` into `col[(ci·k + ky)·k + kx][oy·wo + ox]`.
fn im2col(x: &[f32], s: &ConvShape, h: usize, w: usize, col: &mut [f32]) {
    if s.stride == 1 && s.out_size(h, w) == (h, w) {
        im2col_same(x, s, h, w, col)
    } else {
        im2col_rows(x, s, h, w, col)
    }
}

/// [`im2col`] row by row: any stride.
fn im2col_rows(x: &[f32], s: &ConvShape, h: usize, w: usize, col: &mut [f32]) {
    let (ho, wo) = s.out_size(h, w);
    let n = ho * wo;
    for ci in 0..s.cin {
        let plane = &x[ci * h * w..][..h * w];
        for ky in 0..s.k {
            let (y0, ylo, yhi) = tap_range(s, ky, h, ho);
            for kx in 0..s.k {
                let (x0, xlo, xhi) = tap_range(s, kx, w, wo);
                let row = &mut col[((ci * s.k + ky) * s.k + kx) * n..][..n];
                for (oy, out) in row.chunks_exact_mut(wo).enumerate() {
                    if oy < ylo || oy >= yhi || xlo >= xhi {
                        out.fill(0.0);
                        continue;
                    }
                    let iy = (y0 + (oy * s.stride) as isize) as usize;
                    let src = &plane[iy * w..][..w];
                    out[..xlo].fill(0.0);
                    out[xhi..].fill(0.0);
                    let start = (x0 + (xlo * s.stride) as isize) as usize;
                    if s.stride == 1 {
                        out[xlo..xhi].copy_from_slice(&src[start..start + (xhi - xlo)]);
                    } else {
                        for (v, ix) in out[xlo..xhi].iter_mut().zip((start..).step_by(s.stride)) {
                            *v = src[ix];
                        }
                    }
                }
            }
        }
    }
}

/// [`im2col`] of a stride-1 convolution that keeps the map's size: there a tap's row is the
/// input plane shifted by a constant offset, so the rows inside the image are one contiguous
/// copy, after which the columns that read the padding (which the copy filled with the
/// neighbouring row's ends) are zeroed. Row by row that was a library call per 20–160 values.
fn im2col_same(x: &[f32], s: &ConvShape, h: usize, w: usize, col: &mut [f32]) {
    let n = h * w;
    for ci in 0..s.cin {
        let plane = &x[ci * n..][..n];
        for ky in 0..s.k {
            let (y0, ylo, yhi) = tap_range(s, ky, h, h);
            for kx in 0..s.k {
                let (x0, xlo, xhi) = tap_range(s, kx, w, w);
                let row = &mut col[((ci * s.k + ky) * s.k + kx) * n..][..n];
                if ylo >= yhi || xlo >= xhi {
                    row.fill(0.0);
                    continue;
                }
                row[..ylo * w].fill(0.0);
                row[yhi * w..].fill(0.0);
                // Output (oy, ox) reads input (oy + y0, ox + x0): from output index
                // ylo·w + xlo to (yhi − 1)·w + xhi − 1 every index reads its own plus a fixed
                // offset, all inside the plane.
                let (first, last) = (ylo * w + xlo, (yhi - 1) * w + xhi);
                let from = ((ylo as isize + y0) * w as isize + xlo as isize + x0) as usize;
                row[first..last].copy_from_slice(&plane[from..from + (last - first)]);
                for out in row[ylo * w..yhi * w].chunks_exact_mut(w) {
                    out[..xlo].fill(0.0);
                    out[xhi..].fill(0.0);
                }
            }
        }
    }
}

/// Folds `col` back onto one image's gradient, adding every tap's contribution.
fn col2im(col: &[f32], s: &ConvShape, h: usize, w: usize, dx: &mut [f32]) {
    let (ho, wo) = s.out_size(h, w);
    let n = ho * wo;
    for ci in 0..s.cin {
        let plane = &mut dx[ci * h * w..][..h * w];
        for ky in 0..s.k {
            let (y0, ylo, yhi) = tap_range(s, ky, h, ho);
            for kx in 0..s.k {
                let (x0, xlo, xhi) = tap_range(s, kx, w, wo);
                if xlo >= xhi {
                    continue;
                }
                let row = &col[((ci * s.k + ky) * s.k + kx) * n..][..n];
                for oy in ylo..yhi {
                    let iy = (y0 + (oy * s.stride) as isize) as usize;
                    let dst = &mut plane[iy * w..][..w];
                    let start = (x0 + (xlo * s.stride) as isize) as usize;
                    let g = &row[oy * wo + xlo..oy * wo + xhi];
                    if s.stride == 1 {
                        dst[start..start + g.len()]
                            .iter_mut()
                            .zip(g)
                            .for_each(|(d, g)| *d += g);
                    } else {
                        for (g, ix) in g.iter().zip((start..).step_by(s.stride)) {
                            dst[ix] += g;
                        }
                    }
                }
            }
        }
    }
}

/// Keeps memory the allocator is given back for reuse instead of returning it to the system.
///
/// Why: a training step allocates and frees some forty buffers of one to four megabytes (maps,
/// batch-norm tapes, gradients). glibc hands freed memory at the top of its heaps back to the
/// kernel (and maps the largest requests afresh every time), so each step faulted the same
/// pages in again: about half a million page faults in 40 steps, ~13 % of the step's CPU
/// time. With the trim and mmap thresholds raised the pages stay mapped and are reused; the
/// process keeps its peak heap, which a training run reaches in its first step anyway.
/// Arithmetic is unaffected. Other allocators manage their own memory: nothing to do there.
pub fn retain_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            // SAFETY: mallopt(3) only sets allocator tunables; any value is accepted or
            // refused (a zero return), never undefined behaviour. 32 MiB is glibc's largest
            // mmap threshold on 64-bit targets.
            unsafe {
                libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
                libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
            }
        });
    }
}

thread_local! {
    /// Each worker thread's im2col buffers, kept between calls: a fresh multi-megabyte `Vec`
    /// per image and layer went to the system allocator and back every step, and the page
    /// faults of that churn cost more than the unfolding itself.
    static COLUMNS: std::cell::RefCell<[Vec<f32>; 2]> = const { std::cell::RefCell::new([Vec::new(), Vec::new()]) };
}

/// Runs `f` with this thread's two scratch buffers, grown to `len` each (contents arbitrary).
fn with_columns<R>(len: usize, f: impl FnOnce(&mut [f32], &mut [f32]) -> R) -> R {
    COLUMNS.with(|c| {
        let mut c = c.borrow_mut();
        let [a, b] = &mut *c;
        for v in [&mut *a, &mut *b] {
            if v.len() < len {
                v.resize(len, 0.0);
            }
        }
        f(&mut a[..len], &mut b[..len])
    })
}

/// Convolution of every image with `weight` `[cout, cin, k, k]`, plus `bias` if given.
pub fn conv_forward(x: &Maps, weight: &[f32], bias: Option<&[f32]>, s: &ConvShape) -> Maps {
    assert_eq!(x.c, s.cin, "convolution input channels");
    assert_eq!(weight.len(), s.weight_len(), "convolution weight size");
    let (ho, wo) = s.out_size(x.h, x.w);
    let n = ho * wo;
    let kk = s.cin * s.k * s.k;
    let fill = |y: &mut [MaybeUninit<f32>]| {
        y.par_chunks_mut(s.cout * n)
            .zip(x.data.par_chunks(x.image_len()))
            .for_each(|(yi, xi)| {
                // A 1×1 convolution reads its input as the columns and needs no scratch.
                let scratch = if s.is_pointwise() { 0 } else { kk * n };
                with_columns(scratch, |col, _| {
                    let col: &[f32] = if s.is_pointwise() {
                        xi
                    } else {
                        im2col(xi, s, x.h, x.w, col);
                        col
                    };
                    matmul_into(s.cout, n, kk, yi, weight, (kk, 1), col, (n, 1));
                });
                if let Some(bias) = bias {
                    // SAFETY: the product above wrote all of `yi` (cout·n elements).
                    let yi = unsafe { assume_written(yi) };
                    for (row, b) in yi.chunks_mut(n).zip(bias) {
                        row.iter_mut().for_each(|v| *v += b);
                    }
                }
            })
    };
    // SAFETY: every image's chunk of cout·n values is written whole by its product (an
    // image count of zero writes nothing and has nothing to write).
    let data = unsafe { written(x.b * s.cout * n, fill) };
    Maps::new(data, x.b, s.cout, ho, wo)
}

/// Gradients of a convolution: of the weight, of the bias (when it has one) and, when asked,
/// of the input.
pub struct ConvGrads {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub input: Option<Maps>,
}

/// One image's share of [`ConvGrads`] that is summed over the batch (its input gradient is
/// written in place).
struct ImageGrads {
    dw: Vec<f32>,
    db: Vec<f32>,
}

/// `need_bias`: whether the bias gradient is wanted (a convolution followed by batch norm has
/// no bias, and summing its output gradient per channel is then wasted work); without it
/// [`ConvGrads::bias`] is empty.
pub fn conv_backward(
    x: &Maps,
    weight: &[f32],
    dy: &Maps,
    s: &ConvShape,
    need_input: bool,
    need_bias: bool,
) -> ConvGrads {
    let (ho, wo) = s.out_size(x.h, x.w);
    assert_eq!(
        dy.shape(),
        [x.b, s.cout, ho, wo],
        "convolution gradient shape"
    );
    let n = ho * wo;
    let kk = s.cin * s.k * s.k;
    // Each image's input gradient goes straight into its slice of the batch's: gathering
    // per-image vectors and concatenating them copied every input gradient once more. The
    // slices are zeroed by their own tasks (in parallel, where col2im then adds into them),
    // and a 1×1 convolution's is overwritten by its product without being zeroed at all.
    let len = if need_input { x.data.len() } else { 0 };
    let mut input: Vec<f32> = Vec::with_capacity(len);
    let dx_slices: Vec<Option<&mut [MaybeUninit<f32>]>> = if need_input {
        input.spare_capacity_mut()[..len]
            .chunks_mut(x.image_len())
            .map(Some)
            .collect()
    } else {
        (0..x.b).map(|_| None).collect()
    };
    let per_image: Vec<ImageGrads> = x
        .data
        .par_chunks(x.image_len())
        .zip(dy.data.par_chunks(s.cout * n))
        .zip(dx_slices)
        .map(|((xi, dyi), dx)| {
            with_columns(kk * n, |col, dcol| {
                let col: &[f32] = if s.is_pointwise() {
                    xi
                } else {
                    im2col(xi, s, x.h, x.w, col);
                    col
                };
                // dW_i = dY_i · col_iᵀ
                // SAFETY: the product writes all cout·kk elements of the weight's gradient.
                let dw = unsafe {
                    written(s.weight_len(), |dw| {
                        matmul_into(s.cout, kk, n, dw, dyi, (n, 1), col, (1, n))
                    })
                };
                let db: Vec<f32> = if need_bias {
                    dyi.chunks(n).map(|r| r.iter().sum()).collect()
                } else {
                    Vec::new()
                };
                if let Some(dx) = dx {
                    // dcol = Wᵀ · dY_i; a 1×1 convolution's columns are its input.
                    if s.is_pointwise() {
                        matmul_into(kk, n, s.cout, dx, weight, (1, kk), dyi, (n, 1));
                    } else {
                        matmul(kk, n, s.cout, dcol, weight, (1, kk), dyi, (n, 1));
                        dx.fill(MaybeUninit::new(0.0));
                        // SAFETY: just zeroed.
                        col2im(dcol, s, x.h, x.w, unsafe { assume_written(dx) });
                    }
                }
                ImageGrads { dw, db }
            })
        })
        .collect();
    // SAFETY: every image's slice of the input gradient (kk·n = cin·h·w values for a 1×1
    // convolution, all of them zeroed otherwise) was written above; `len` is 0 without it.
    unsafe { input.set_len(len) };
    let mut weight_grad = vec![0.0; s.weight_len()];
    let mut bias_grad = vec![0.0; if need_bias { s.cout } else { 0 }];
    for ImageGrads { dw, db } in per_image {
        weight_grad.iter_mut().zip(&dw).for_each(|(a, b)| *a += b);
        bias_grad.iter_mut().zip(&db).for_each(|(a, b)| *a += b);
    }
    ConvGrads {
        weight: weight_grad,
        bias: bias_grad,
        input: need_input.then(|| Maps::new(input, x.b, x.c, x.h, x.w)),
    }
}

/// Batch norm's epsilon, as burn's `BatchNorm` default.
pub const BN_EPSILON: f64 = 1e-5;

/// What batch norm + ReLU in training mode keeps for its backward pass.
pub struct BnTape {
    /// The normalised input, `(z − mean) / sqrt(var + ε)`.
    pub xhat: Maps,
    /// The output after the ReLU.
    pub out: Maps,
    pub inv_std: Vec<f32>,
    /// The batch's mean and (biased) variance per channel, for the running statistics.
    pub mean: Vec<f32>,
    pub var: Vec<f32>,
}

/// Channels whose sums [`channel_sums`] runs side by side.
const SUM_LANES: usize = 4;

/// Per-channel sums over batch and space of each of the `N` terms `f(channel, plane offset,
/// j)` for every plane element `j`, element by element in order within an image, then image
/// by image in order.
///
/// Why side by side: each sum is a chain of dependent `f64` additions (their order is part of
/// the trained weights, so they cannot be reassociated into SIMD lanes), which runs at the
/// adder's latency; `SUM_LANES` channels and `N` terms summed in the same loop are independent
/// chains the CPU overlaps, each still added in exactly the order of a plain loop.
fn channel_sums<const N: usize>(
    m: &Maps,
    f: impl Fn(usize, usize, usize) -> [f64; N] + Sync,
) -> [Vec<f64>; N] {
    let hw = m.h * m.w;
    let per_image: Vec<Vec<[f64; N]>> = (0..m.b)
        .into_par_iter()
        .map(|b| {
            let mut sums = vec![[-0.0; N]; m.c];
            for (group, out) in sums.chunks_mut(SUM_LANES).enumerate() {
                let c0 = group * SUM_LANES;
                let mut acc = [[-0.0f64; N]; SUM_LANES];
                let lanes = out.len();
                let bases: [usize; SUM_LANES] =
                    std::array::from_fn(|q| (b * m.c + c0 + q.min(lanes - 1)) * hw);
                if lanes == SUM_LANES {
                    for j in 0..hw {
                        for q in 0..SUM_LANES {
                            let v = f(c0 + q, bases[q], j);
                            for t in 0..N {
                                acc[q][t] += v[t];
                            }
                        }
                    }
                } else {
                    for (q, a) in acc.iter_mut().enumerate().take(lanes) {
                        for j in 0..hw {
                            let v = f(c0 + q, bases[q], j);
                            for t in 0..N {
                                a[t] += v[t];
                            }
                        }
                    }
                }
                out.copy_from_slice(&acc[..lanes]);
            }
            sums
        })
        .collect();
    let mut sums: [Vec<f64>; N] = std::array::from_fn(|_| vec![0.0; m.c]);
    for img in per_image {
        for (c, v) in img.iter().enumerate() {
            for t in 0..N {
                sums[t][c] += v[t];
            }
        }
    }
    sums
}

/// Batch norm over batch and space with the batch's statistics, then ReLU.
pub fn bn_relu_forward(z: &Maps, gamma: &[f32], beta: &[f32]) -> BnTape {
    let count = (z.b * z.h * z.w) as f64;
    let hw = z.h * z.w;
    let v = &z.data;
    let [mean] = channel_sums(z, |_, base, j| [f64::from(v[base + j])]);
    let mean: Vec<f64> = mean.into_iter().map(|s| s / count).collect();
    let [var] = channel_sums(z, |c, base, j| {
        let d = f64::from(v[base + j]) - mean[c];
        [d * d]
    });
    let var: Vec<f64> = var.into_iter().map(|s| s / count).collect();
    let inv_std: Vec<f32> = var
        .iter()
        .map(|v| (1.0 / (v + BN_EPSILON).sqrt()) as f32)
        .collect();
    let mean32: Vec<f32> = mean.iter().map(|&m| m as f32).collect();
    let len = z.data.len();
    let mut out = Vec::new();
    let fill = |xhat: &mut [MaybeUninit<f32>]| {
        let fill_out = |out: &mut [MaybeUninit<f32>]| {
            xhat.par_chunks_mut(hw)
                .zip(out.par_chunks_mut(hw))
                .zip(z.data.par_chunks(hw))
                .enumerate()
                .for_each(|(plane, ((xh, o), zi))| {
                    let c = plane % z.c;
                    let (m, s, g, b) = (mean32[c], inv_std[c], gamma[c], beta[c]);
                    for ((xh, o), &v) in xh.iter_mut().zip(o.iter_mut()).zip(zi) {
                        let normalised = (v - m) * s;
                        xh.write(normalised);
                        o.write((normalised * g + b).max(0.0));
                    }
                })
        };
        // SAFETY: the planes of `out`, as those of `xhat`, pair with the planes of `z`, which
        // cover all `len` elements, and every element of each is written.
        out = unsafe { written(len, fill_out) };
    };
    // SAFETY: as above, for `xhat`.
    let xhat = unsafe { written(len, fill) };
    let shape = |data| Maps::new(data, z.b, z.c, z.h, z.w);
    BnTape {
        xhat: shape(xhat),
        out: shape(out),
        inv_std,
        mean: mean32,
        var: var.iter().map(|&v| v as f32).collect(),
    }
}

/// Gradients of batch norm + ReLU: of the input, of gamma and of beta. The output gradient
/// is taken by value: its buffer becomes the input gradient.
pub fn bn_relu_backward(tape: &BnTape, gamma: &[f32], dout: Maps) -> (Maps, Vec<f32>, Vec<f32>) {
    let m = &tape.xhat;
    assert_eq!(dout.shape(), m.shape(), "batch-norm gradient shape");
    let hw = m.h * m.w;
    let count = (m.b * hw) as f32;
    // The gradient through the ReLU: zero where the output was clipped.
    let mut g = dout;
    g.data
        .par_chunks_mut(hw)
        .zip(tape.out.data.par_chunks(hw))
        .for_each(|(g, o)| {
            g.iter_mut()
                .zip(o)
                .for_each(|(g, &o)| *g = if o > 0.0 { *g } else { 0.0 })
        });
    let (gd, xd) = (&g.data, &m.data);
    let [dbeta, dgamma] = channel_sums(m, |_, base, j| {
        [
            f64::from(gd[base + j]),
            f64::from(gd[base + j] * xd[base + j]),
        ]
    });
    let narrow = |v: Vec<f64>| -> Vec<f32> { v.into_iter().map(|v| v as f32).collect() };
    let (dbeta, dgamma) = (narrow(dbeta), narrow(dgamma));
    g.data
        .par_chunks_mut(hw)
        .zip(m.data.par_chunks(hw))
        .enumerate()
        .for_each(|(plane, (d, xh))| {
            let c = plane % m.c;
            let scale = gamma[c] * tape.inv_std[c] / count;
            let (db, dg) = (dbeta[c], dgamma[c]);
            for (d, &xh) in d.iter_mut().zip(xh) {
                *d = scale * (count * *d - db - xh * dg);
            }
        });
    (g, dgamma, dbeta)
}

/// A new `[b, c, h, w]` map whose every plane is `fill(out plane, source plane)` of `src`'s
/// planes, in parallel (the shape of every resize and its gradient).
///
/// Each output plane starts at zero, zeroed by its own task rather than on the calling thread
/// before the parallel part.
fn map_planes(src: &Maps, h: usize, w: usize, fill: impl Fn(&mut [f32], &[f32]) + Sync) -> Maps {
    let planes = |out: &mut [MaybeUninit<f32>]| {
        out.par_chunks_mut(h * w)
            .zip(src.data.par_chunks(src.h * src.w))
            .for_each(|(o, s)| {
                o.fill(MaybeUninit::new(0.0));
                // SAFETY: just zeroed.
                fill(unsafe { assume_written(o) }, s)
            })
    };
    // SAFETY: the b·c planes of h·w values pair with the source's b·c planes, each zeroed.
    let data = unsafe { written(src.b * src.c * h * w, planes) };
    Maps::new(data, src.b, src.c, h, w)
}

/// Nearest-neighbour source index of every output coordinate, as burn's `interpolate`
/// computes it: `floor(o · in / out)`.
fn nearest_index(input: usize, output: usize) -> Vec<usize> {
    let ratio = input as f64 / output as f64;
    (0..output)
        .map(|o| ((o as f64 * ratio).floor() as usize).min(input - 1))
        .collect()
}

/// Nearest-neighbour resize of every map to `h × w`.
pub fn upsample_nearest(x: &Maps, h: usize, w: usize) -> Maps {
    let (iy, ix) = (nearest_index(x.h, h), nearest_index(x.w, w));
    map_planes(x, h, w, |out, src| {
        for (oy, row) in out.chunks_mut(w).enumerate() {
            let s = &src[iy[oy] * x.w..][..x.w];
            row.iter_mut().zip(&ix).for_each(|(v, &i)| *v = s[i]);
        }
    })
}

/// Gradient of [`upsample_nearest`] with respect to its `ih × iw` input.
pub fn upsample_nearest_backward(dy: &Maps, ih: usize, iw: usize) -> Maps {
    let (iy, ix) = (nearest_index(ih, dy.h), nearest_index(iw, dy.w));
    map_planes(dy, ih, iw, |d, g| {
        for (oy, row) in g.chunks(dy.w).enumerate() {
            let dst = &mut d[iy[oy] * iw..][..iw];
            row.iter().zip(&ix).for_each(|(v, &i)| dst[i] += v);
        }
    })
}

/// Bilinear taps of every output coordinate with `align_corners = false`, as burn's
/// `interpolate` computes them: the two source indices and the weight of the second.
fn bilinear_taps(input: usize, output: usize) -> Vec<(usize, usize, f32)> {
    let ratio = input as f64 / output as f64;
    (0..output)
        .map(|o| {
            let src = (o as f64 + 0.5) * ratio - 0.5;
            let lo = src.floor().max(0.0) as usize;
            let hi = (lo + 1).min(input - 1);
            (lo, hi, (src - lo as f64).max(0.0) as f32)
        })
        .collect()
}

/// Bilinear resize of every map to `h × w` (`align_corners = false`).
pub fn upsample_bilinear(x: &Maps, h: usize, w: usize) -> Maps {
    let (ty, tx) = (bilinear_taps(x.h, h), bilinear_taps(x.w, w));
    map_planes(x, h, w, |out, src| {
        for (oy, row) in out.chunks_mut(w).enumerate() {
            let (y0, y1, wy) = ty[oy];
            let (r0, r1) = (&src[y0 * x.w..][..x.w], &src[y1 * x.w..][..x.w]);
            for (v, &(x0, x1, wx)) in row.iter_mut().zip(&tx) {
                *v = r0[x0] * (1.0 - wx) * (1.0 - wy)
                    + r0[x1] * wx * (1.0 - wy)
                    + r1[x0] * (1.0 - wx) * wy
                    + r1[x1] * wx * wy;
            }
        }
    })
}

/// Gradient of [`upsample_bilinear`] with respect to its `ih × iw` input.
pub fn upsample_bilinear_backward(dy: &Maps, ih: usize, iw: usize) -> Maps {
    let (ty, tx) = (bilinear_taps(ih, dy.h), bilinear_taps(iw, dy.w));
    map_planes(dy, ih, iw, |d, g| {
        for (oy, row) in g.chunks(dy.w).enumerate() {
            let (y0, y1, wy) = ty[oy];
            for (&v, &(x0, x1, wx)) in row.iter().zip(&tx) {
                d[y0 * iw + x0] += v * (1.0 - wx) * (1.0 - wy);
                d[y0 * iw + x1] += v * wx * (1.0 - wy);
                d[y1 * iw + x0] += v * (1.0 - wx) * wy;
                d[y1 * iw + x1] += v * wx * wy;
            }
        }
    })
}

/// Every element of `[b, k·r², h, w]` with the index it takes in `[b, k, r·h, r·w]`:
/// channel `k·r² + dy·r + dx` becomes pixel `(r·y + dy, r·x + dx)` of map `k`.
fn shuffle_pairs(
    b: usize,
    c: usize,
    h: usize,
    w: usize,
    r: usize,
) -> impl Iterator<Item = (usize, usize)> {
    let k = c / (r * r);
    let (hr, wr) = (h * r, w * r);
    (0..b * c * h * w).map(move |i| {
        let (xx, yy) = (i % w, (i / w) % h);
        let (ch, bb) = ((i / (w * h)) % c, i / (w * h * c));
        let (kk, sub) = (ch / (r * r), ch % (r * r));
        let (dy, dx) = (sub / r, sub % r);
        (i, ((bb * k + kk) * hr + r * yy + dy) * wr + r * xx + dx)
    })
}

/// Rearranges `[b, k·r², h, w]` into `[b, k, r·h, r·w]` (the model's `pixel_shuffle`).
pub fn pixel_shuffle(x: &Maps, r: usize) -> Maps {
    if r == 1 {
        return x.clone();
    }
    let mut y = Maps::zeros(x.b, x.c / (r * r), x.h * r, x.w * r);
    for (low, high) in shuffle_pairs(x.b, x.c, x.h, x.w, r) {
        y.data[high] = x.data[low];
    }
    y
}

/// The inverse permutation of [`pixel_shuffle`], which is also its gradient.
pub fn pixel_unshuffle(y: &Maps, r: usize) -> Maps {
    if r == 1 {
        return y.clone();
    }
    let mut x = Maps::zeros(y.b, y.c * r * r, y.h / r, y.w / r);
    for (low, high) in shuffle_pairs(x.b, x.c, x.h, x.w, r) {
        x.data[low] = y.data[high];
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_maps(b: usize, c: usize, h: usize, w: usize, rng: &mut ChaCha8Rng) -> Maps {
        let data = (0..b * c * h * w)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        Maps::new(data, b, c, h, w)
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// The side-by-side channel sums are, to the bit, the plain loop they replaced: each
    /// channel's terms added one after another within an image, then the images in order; with
    /// a channel count that leaves a partial group of lanes.
    #[test]
    fn channel_sums_add_in_the_plain_order() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let m = random_maps(3, 6, 5, 7, &mut rng);
        let hw = m.h * m.w;
        let term = |c: usize, base: usize, j: usize| {
            let v = f64::from(m.data[base + j]);
            [v, v * v * (c + 1) as f64]
        };
        let [first, second] = channel_sums(&m, term);
        for c in 0..m.c {
            let mut plain = [0.0f64; 2];
            for b in 0..m.b {
                let base = (b * m.c + c) * hw;
                for (t, total) in plain.iter_mut().enumerate() {
                    let image: f64 = (0..hw).map(|j| term(c, base, j)[t]).sum();
                    *total += image;
                }
            }
            assert_eq!(first[c].to_bits(), plain[0].to_bits(), "channel {c}");
            assert_eq!(second[c].to_bits(), plain[1].to_bits(), "channel {c}");
        }
    }

    /// The contiguous unfolding of stride-1 convolutions is, to the bit, the row-by-row
    /// one, for 3×3 kernels at dilations 1–3 (a tap wholly in the padding included) and 1×1.
    #[test]
    fn im2col_same_equals_the_row_by_row_unfolding() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        for (k, dilation, h, w) in [
            (3, 1, 9, 11),
            (3, 2, 12, 10),
            (3, 3, 4, 5),
            (3, 3, 3, 5),
            (1, 1, 6, 7),
        ] {
            let s = ConvShape {
                cin: 3,
                cout: 2,
                k,
                stride: 1,
                dilation,
            };
            assert_eq!(s.out_size(h, w), (h, w));
            let x = random_maps(1, 3, h, w, &mut rng);
            let len = 3 * k * k * h * w;
            // Garbage first, so a value the unfolding fails to write shows.
            let (mut fast, mut plain) = (vec![f32::NAN; len], vec![f32::NAN; len]);
            im2col_same(&x.data, &s, h, w, &mut fast);
            im2col_rows(&x.data, &s, h, w, &mut plain);
            assert_eq!(bits(&fast), bits(&plain), "k {k}, dilation {dilation}");
        }
    }

    /// The convolution's gradients, with the input gradient written in place, are to the bit
    /// those of the straightforward per-image form (im2col, the two products, col2im into a
    /// fresh image, then the batch sums in image order), for strided, dilated and 1×1 shapes.
    #[test]
    fn conv_backward_equals_the_per_image_reference() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let shapes = [
            (3, 2, 1, 3, 5, 11, 9),
            (3, 1, 2, 4, 4, 10, 8),
            (1, 1, 1, 6, 3, 7, 5),
        ];
        for (k, stride, dilation, cin, cout, h, w) in shapes {
            let s = ConvShape {
                cin,
                cout,
                k,
                stride,
                dilation,
            };
            let x = random_maps(3, cin, h, w, &mut rng);
            let (ho, wo) = s.out_size(h, w);
            let dy = random_maps(3, cout, ho, wo, &mut rng);
            let weight: Vec<f32> = (0..s.weight_len())
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let got = conv_backward(&x, &weight, &dy, &s, true, true);
            let (n, kk) = (ho * wo, cin * k * k);
            let (mut dw, mut db, mut dx) = (vec![0.0; s.weight_len()], vec![0.0; cout], vec![]);
            for (xi, dyi) in x.data.chunks(x.image_len()).zip(dy.data.chunks(cout * n)) {
                let mut col = vec![0.0; kk * n];
                im2col(xi, &s, h, w, &mut col);
                let col = if s.is_pointwise() { xi.to_vec() } else { col };
                let mut dwi = vec![0.0; s.weight_len()];
                matmul(cout, kk, n, &mut dwi, dyi, (n, 1), &col, (1, n));
                let dbi: Vec<f32> = dyi.chunks(n).map(|r| r.iter().sum()).collect();
                let mut dcol = vec![0.0; kk * n];
                matmul(kk, n, cout, &mut dcol, &weight, (1, kk), dyi, (n, 1));
                let mut dxi = vec![0.0; x.image_len()];
                if s.is_pointwise() {
                    dxi = dcol;
                } else {
                    col2im(&dcol, &s, h, w, &mut dxi);
                }
                dw.iter_mut().zip(&dwi).for_each(|(a, b)| *a += b);
                db.iter_mut().zip(&dbi).for_each(|(a, b)| *a += b);
                dx.extend(dxi);
            }
            let what = format!("k {k}, stride {stride}, dilation {dilation}");
            assert_eq!(bits(&got.weight), bits(&dw), "weight, {what}");
            assert_eq!(bits(&got.bias), bits(&db), "bias, {what}");
            let input = got.input.expect("the input gradient was asked for");
            assert_eq!(bits(&input.data), bits(&dx), "input, {what}");
            let without = conv_backward(&x, &weight, &dy, &s, false, false);
            assert!(without.input.is_none() && without.bias.is_empty());
            assert_eq!(bits(&without.weight), bits(&dw), "weight alone, {what}");
        }
    }
}
