//! The fused sparse convolution on flex's raw storage: per kernel offset, gather the offset's
//! rows into one reused contiguous buffer, one GEMM (the `gemm` crate flex's matmul calls, with
//! the same arguments) into a second reused buffer, and a scatter-add straight into the output
//! slice; `dL/dW_k` is written by its GEMM straight into its block of the gradient.
//!
//! Against the same sum written over burn primitives (`select`, `matmul`, `select_assign`) this
//! drops a fresh gathered tensor per offset and the primitives' index checks and conversions;
//! against flex's matmul it drops a fresh, zeroed product per offset (zeroing those took about
//! a tenth of a profiled run: the kernel clearing fresh pages, and `memset`). The backward
//! gathers `g`'s rows once per offset for both `dL/dx` and `dL/dW_k`. Row copies and sums run
//! at a compile-time width for the layer widths MinkUNet has, so a narrow row is a few moves
//! rather than a `memcpy` call.
//!
//! Threads: gathers split the buffer into row blocks; scatters split the destination into row
//! ranges, each owning the pairs whose destination falls inside it (the data layer lists each
//! offset's pairs in ascending row order, so a range's pairs are one run found by binary
//! search; an offset whose rows are not ascending is scattered by one thread). No two threads
//! write the same row, so there is no race and the sums do not depend on the thread count.

use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{DType, Element, Flex, TensorData, TensorMetadata};
use rayon::prelude::*;

/// Rows below which a gather or scatter runs on the calling thread (fork cost beats the work).
const PAR_MIN_ROWS: usize = 512;

/// Row block of a parallel gather.
const GATHER_BLOCK: usize = 256;

/// `m·n·k` from which a GEMM runs on rayon's pool: flex's own threshold for its matmul, so that
/// the products split over threads exactly as they did through it.
const GEMM_PAR_MIN: usize = 192 * 192 * 192;

/// The element types the raw kernels run on; other dtypes take the primitive-op path.
pub(super) trait Real:
    Copy + Default + Send + Sync + std::ops::AddAssign + Element + 'static
{
    /// The multiplicative identity (GEMM's factor on the product).
    const ONE: Self;
    /// The view of a contiguous tensor's elements.
    fn view(t: &FlexTensor) -> &[Self];
}

macro_rules! real {
    ($t:ty) => {
        impl Real for $t {
            const ONE: Self = 1.0;
            fn view(t: &FlexTensor) -> &[Self] {
                t.as_slice::<$t>().expect("a contiguous tensor of this dtype")
            }
        }
    };
}
real!(f32);
real!(f64);

/// The kernel map as host row lists.
pub(super) struct Map<'a> {
    /// Input row of every listed pair, offset after offset.
    pub inputs: Vec<usize>,
    /// Output row of every listed pair.
    pub outputs: Vec<usize>,
    /// `[k, start, len]` of each listed offset.
    pub offsets: &'a [[usize; 3]],
    /// The offset whose pairs are `(i, i)` for every row.
    pub identity: Option<usize>,
}

impl<'a> Map<'a> {
    pub fn new(
        inputs: &FlexTensor,
        outputs: &FlexTensor,
        offsets: &'a [[usize; 3]],
        identity: Option<usize>,
    ) -> Self {
        Map { inputs: rows(inputs), outputs: rows(outputs), offsets, identity }
    }

    /// `(k, input rows, output rows)` of each listed offset.
    fn iter(&self) -> impl Iterator<Item = (usize, &[usize], &[usize])> + '_ {
        self.offsets.iter().map(|&[k, start, len]| {
            (k, &self.inputs[start..start + len], &self.outputs[start..start + len])
        })
    }

    fn max_len(&self) -> usize {
        self.offsets.iter().map(|o| o[2]).max().unwrap_or(0)
    }
}

/// An index tensor's rows (negative rows become huge and fail the slice bound checks).
fn rows(t: &FlexTensor) -> Vec<usize> {
    let t = contiguous(t.clone());
    match t.dtype() {
        DType::I32 => t.as_slice::<i32>().map(|s| s.iter().map(|&r| r as usize).collect()),
        DType::I64 => t.as_slice::<i64>().map(|s| s.iter().map(|&r| r as usize).collect()),
        DType::U32 => t.as_slice::<u32>().map(|s| s.iter().map(|&r| r as usize).collect()),
        other => panic!("sparse conv: row indices of dtype {other:?}"),
    }
    .expect("a contiguous index tensor")
}

/// `t` with a contiguous layout.
fn contiguous(t: FlexTensor) -> FlexTensor {
    if t.is_contiguous() { t } else { t.to_contiguous() }
}

/// A matrix over a slice: element `(r, c)` at `r · rs + c · cs`.
#[derive(Clone, Copy)]
struct Mat<'a, E> {
    data: &'a [E],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a, E> Mat<'a, E> {
    /// The row-major `rows × cols` matrix at the start of `data`.
    fn row_major(data: &'a [E], rows: usize, cols: usize) -> Self {
        Mat { data, rows, cols, rs: cols, cs: 1 }
    }

    /// The transpose, sharing the elements.
    fn t(self) -> Self {
        Mat { rows: self.cols, cols: self.rows, rs: self.cs, cs: self.rs, ..self }
    }

    /// Whether every element lies inside `data` (what makes the GEMM's reads sound).
    fn in_bounds(&self) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1) * self.rs + (self.cols - 1) * self.cs < self.data.len()
    }
}

/// `dst = a · b`, `dst` row-major `[a.rows, b.cols]`, overwritten (never read).
///
/// The crate's only unsafe call outside the allocator: `gemm` takes raw pointers and strides;
/// the checks below are what it would otherwise trust.
#[allow(unsafe_code)]
fn gemm<E: Real>(dst: &mut [E], a: Mat<'_, E>, b: Mat<'_, E>) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert!(
        b.rows == k && dst.len() == m * n,
        "gemm: shapes {m}×{k} · {}×{n} into {}",
        b.rows,
        dst.len()
    );
    assert!(a.in_bounds() && b.in_bounds(), "gemm: a view reaches past its slice");
    if k == 0 {
        dst.fill(E::default());
        return;
    }
    if m == 0 || n == 0 {
        return;
    }
    let parallelism = if m * n * k >= GEMM_PAR_MIN {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    let s = |v: usize| v as isize;
    // SAFETY: the shapes are checked above; every element of `a` and `b` lies inside its slice
    // (`in_bounds`), `dst` holds exactly `m · n` elements at row stride `n`, and `dst` is a
    // `&mut` borrow, so it aliases neither input. `read_dst` is false: `dst` is only written.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            s(n),
            false,
            a.data.as_ptr(),
            s(a.cs),
            s(a.rs),
            b.data.as_ptr(),
            s(b.cs),
            s(b.rs),
            E::default(),
            E::ONE,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// `$body(c)` with `c` a constant when `$c` is one of MinkUNet's common row widths (widths
/// 0.25–1 of its 8–256 channels): `$body` is inlined, so each arm's loops run at a
/// compile-time width (a narrow row is a few moves, not a `memcpy` call); other widths run it as
/// it is.
macro_rules! at_width {
    ($c:expr, $body:expr) => {
        match $c {
            8 => $body(8),
            16 => $body(16),
            24 => $body(24),
            32 => $body(32),
            48 => $body(48),
            64 => $body(64),
            c => $body(c),
        }
    };
}

/// `dst` row `j` = `src` row `idx[j]`, rows of `c` elements.
fn copy_rows<E: Real>(dst: &mut [E], src: &[E], idx: &[usize], c: usize) {
    #[inline(always)]
    fn rows<E: Real>(dst: &mut [E], src: &[E], idx: &[usize], c: usize) {
        for (d, &r) in dst.chunks_exact_mut(c).zip(idx) {
            d.copy_from_slice(&src[r * c..(r + 1) * c]);
        }
    }
    at_width!(c, |c| rows(dst, src, idx, c))
}

/// `dst` row `idx[p] - base` += `src` row `p`, rows of `c` elements.
fn add_rows<E: Real>(dst: &mut [E], base: usize, idx: &[usize], src: &[E], c: usize) {
    #[inline(always)]
    fn rows<E: Real>(dst: &mut [E], base: usize, idx: &[usize], src: &[E], c: usize) {
        for (s, &r) in src.chunks_exact(c).zip(idx) {
            let d = &mut dst[(r - base) * c..(r - base + 1) * c];
            for (a, &b) in d.iter_mut().zip(s) {
                *a += b;
            }
        }
    }
    at_width!(c, |c| rows(dst, base, idx, src, c))
}

/// Gathers `src`'s rows `idx` (`c` columns) into the first `idx.len()` rows of `buf`, and
/// returns them.
fn gather<'b, E: Real>(buf: &'b mut [E], src: &[E], idx: &[usize], c: usize) -> &'b [E] {
    let dst = &mut buf[..idx.len() * c];
    if parallel(idx.len()) {
        dst.par_chunks_mut(GATHER_BLOCK * c)
            .zip(idx.par_chunks(GATHER_BLOCK))
            .for_each(|(d, i)| copy_rows(d, src, i, c));
    } else {
        copy_rows(dst, src, idx, c);
    }
    dst
}

fn parallel(rows: usize) -> bool {
    rows >= PAR_MIN_ROWS && rayon::current_num_threads() > 1
}

/// `dst[idx[p]] += src[p]` for every row `p` of `src` (`c` columns).
fn scatter_add<E: Real>(dst: &mut [E], c: usize, idx: &[usize], src: &[E]) {
    let threads = rayon::current_num_threads();
    if !parallel(idx.len()) || !idx.is_sorted() {
        return add_rows(dst, 0, idx, src, c);
    }
    // Destination row ranges of about equal pair counts; each range's pairs are one run.
    let parts = threads * 4;
    let mut bounds = Vec::with_capacity(parts + 1);
    bounds.push(0);
    for t in 1..parts {
        bounds.push(idx[t * idx.len() / parts]);
    }
    bounds.push(dst.len() / c);
    bounds.dedup();
    let mut jobs = Vec::with_capacity(bounds.len());
    let mut rest = dst;
    for w in bounds.windows(2) {
        let (head, tail) = rest.split_at_mut((w[1] - w[0]) * c);
        rest = tail;
        let (a, b) = (idx.partition_point(|&r| r < w[0]), idx.partition_point(|&r| r < w[1]));
        jobs.push((head, w[0], a..b));
    }
    jobs.into_par_iter().for_each(|(d, base, p)| {
        add_rows(d, base, &idx[p.clone()], &src[p.start * c..p.end * c], c);
    });
}

/// A `[rows, cols]` flex tensor owning `data`.
fn tensor<E: Real>(data: Vec<E>, rows: usize, cols: usize) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(data, [rows, cols]))
}

/// The forward: `out = x · W_identity + Σ_k scatter_add(out_k, x[in_k] · W_k)`.
pub(super) fn forward<E: Real>(
    x: FloatTensor<Flex>,
    weight: FloatTensor<Flex>,
    map: &Map<'_>,
    num_outputs: usize,
) -> FloatTensor<Flex> {
    let x = contiguous(x);
    let weight = contiguous(weight);
    let (cin, cout) = (weight.shape()[1], weight.shape()[2]);
    let (xs, ws) = (E::view(&x), E::view(&weight));
    let w = |k: usize| Mat::row_major(&ws[k * cin * cout..(k + 1) * cin * cout], cin, cout);
    let mut out = vec![E::default(); num_outputs * cout];
    if let Some(k) = map.identity {
        gemm(&mut out, Mat::row_major(xs, x.shape()[0], cin), w(k));
    }
    let rows = map.max_len();
    let (mut xbuf, mut ybuf) = (vec![E::default(); rows * cin], vec![E::default(); rows * cout]);
    for (k, i, o) in map.iter() {
        let xk = gather(&mut xbuf, xs, i, cin);
        let y = &mut ybuf[..i.len() * cout];
        gemm(y, Mat::row_major(xk, i.len(), cin), w(k));
        scatter_add(&mut out, cout, o, y);
    }
    tensor(out, num_outputs, cout)
}

/// The backward for `g = dL/d out`: `(dL/dx, dL/dW)`, each only when wanted.
pub(super) fn backward<E: Real>(
    x: FloatTensor<Flex>,
    weight: FloatTensor<Flex>,
    map: &Map<'_>,
    g: FloatTensor<Flex>,
    want_x: bool,
    want_w: bool,
) -> (Option<FloatTensor<Flex>>, Option<FloatTensor<Flex>>) {
    let x = contiguous(x);
    let weight = contiguous(weight);
    let g = contiguous(g);
    let (kv, cin, cout) = (weight.shape()[0], weight.shape()[1], weight.shape()[2]);
    let (n_in, n_out) = (x.shape()[0], g.shape()[0]);
    let (xs, gs, ws) = (E::view(&x), E::view(&g), E::view(&weight));
    let block = cin * cout;
    let w = |k: usize| Mat::row_major(&ws[k * block..(k + 1) * block], cin, cout);
    let mut gx = want_x.then(|| vec![E::default(); n_in * cin]);
    let mut gw = want_w.then(|| vec![E::default(); kv * block]);
    if let Some(k) = map.identity {
        let gm = Mat::row_major(gs, n_out, cout);
        if let Some(gx) = gx.as_mut() {
            gemm(gx, gm, w(k).t());
        }
        if let Some(gw) = gw.as_mut() {
            gemm(&mut gw[k * block..(k + 1) * block], Mat::row_major(xs, n_in, cin).t(), gm);
        }
    }
    let rows = map.max_len();
    let mut gbuf = vec![E::default(); rows * cout];
    let mut dbuf = vec![E::default(); if want_x { rows * cin } else { 0 }];
    let mut xbuf = vec![E::default(); if want_w { rows * cin } else { 0 }];
    for (k, i, o) in map.iter() {
        let n = o.len();
        let gk = Mat::row_major(gather(&mut gbuf, gs, o, cout), n, cout);
        if let Some(gx) = gx.as_mut() {
            let d = &mut dbuf[..n * cin];
            gemm(d, gk, w(k).t());
            scatter_add(gx, cin, i, d);
        }
        if let Some(gw) = gw.as_mut() {
            let xk = Mat::row_major(gather(&mut xbuf, xs, i, cin), n, cin);
            gemm(&mut gw[k * block..(k + 1) * block], xk.t(), gk);
        }
    }
    (
        gx.map(|v| tensor(v, n_in, cin)),
        gw.map(|v| FlexTensor::from_data(TensorData::new(v, [kv, cin, cout]))),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `a · b` by the definition.
    fn naive(a: Mat<'_, f64>, b: Mat<'_, f64>) -> Vec<f64> {
        let at = |m: &Mat<'_, f64>, r: usize, c: usize| m.data[r * m.rs + c * m.cs];
        let mut out = vec![0.0; a.rows * b.cols];
        for r in 0..a.rows {
            for c in 0..b.cols {
                out[r * b.cols + c] = (0..a.cols).map(|j| at(&a, r, j) * at(&b, j, c)).sum();
            }
        }
        out
    }

    /// The strided GEMM equals the definition for plain and transposed views (exact: small
    /// integers), overwrites what `dst` held, and gives zeros for an empty inner dimension.
    #[test]
    fn gemm_of_plain_and_transposed_views_equals_the_definition() {
        let a: Vec<f64> = (0..12).map(|v| f64::from(v % 5) - 2.0).collect();
        let b: Vec<f64> = (0..20).map(|v| f64::from(v % 7) - 3.0).collect();
        let cases = [
            (Mat::row_major(&a, 3, 4), Mat::row_major(&b, 4, 5)),
            (Mat::row_major(&a, 4, 3).t(), Mat::row_major(&b, 5, 4).t()),
            (Mat::row_major(&a, 3, 4), Mat::row_major(&b, 5, 4).t()),
        ];
        for (x, y) in cases {
            let mut dst = vec![99.0; x.rows * y.cols];
            gemm(&mut dst, x, y);
            assert_eq!(dst, naive(x, y));
        }
        let mut dst = vec![7.0; 6];
        gemm(&mut dst, Mat::row_major(&a[..0], 2, 0), Mat::row_major(&b[..0], 0, 3));
        assert_eq!(dst, vec![0.0; 6]);
        assert!(Mat::row_major(&a[..5], 1, 5).t().in_bounds());
        assert!(!Mat::row_major(&a[..5], 2, 3).in_bounds());
    }

    /// A view that reaches past its slice is refused before the unchecked GEMM reads it.
    #[test]
    #[should_panic(expected = "reaches past its slice")]
    fn gemm_refuses_a_view_past_its_slice() {
        let a = vec![1.0f64; 5];
        let mut dst = vec![0.0; 6];
        gemm(&mut dst, Mat::row_major(&a, 2, 3), Mat::row_major(&a[..3], 3, 3));
    }

    /// Rows copied and added at every compile-time width and at a run-time one agree with
    /// plain indexing.
    #[test]
    fn row_copies_and_sums_at_fixed_and_runtime_widths() {
        for c in [3, 8, 16, 24, 32, 48, 64, 96] {
            let src: Vec<f32> = (0..10 * c).map(|v| v as f32).collect();
            let idx = [7, 0, 9, 3];
            let mut dst = vec![0.0f32; idx.len() * c];
            copy_rows(&mut dst, &src, &idx, c);
            for (j, &r) in idx.iter().enumerate() {
                assert_eq!(dst[j * c..(j + 1) * c], src[r * c..(r + 1) * c], "copy, width {c}");
            }
            let mut sum = src.clone();
            add_rows(&mut sum, 0, &idx, &dst, c);
            for r in 0..10 {
                let k = if idx.contains(&r) { 2.0 } else { 1.0 };
                let want: Vec<f32> = src[r * c..(r + 1) * c].iter().map(|v| v * k).collect();
                assert_eq!(sum[r * c..(r + 1) * c], want[..], "add, width {c}, row {r}");
            }
        }
    }
}
