//! The fused sparse convolution on flex's raw storage: per kernel offset, gather the offset's
//! rows into one reused contiguous buffer, one GEMM (flex's `gemm`-backed matmul on that
//! buffer and a zero-copy view of `W_k`), and a scatter-add straight into the output slice.
//!
//! Against the same sum written over burn primitives (`select`, `matmul`, `select_assign`) this
//! drops a fresh gathered tensor per offset and the primitives' index checks and conversions;
//! the backward gathers `g`'s rows once per offset for both `dL/dx` and `dL/dW_k`.
//!
//! Threads: gathers split the buffer into row blocks; scatters split the destination into row
//! ranges, each owning the pairs whose destination falls inside it (the data layer lists each
//! offset's pairs in ascending row order, so a range's pairs are one run found by binary
//! search; an offset whose rows are not ascending is scattered by one thread). No two threads
//! write the same row, so there is no race and the sums do not depend on the thread count.

use burn::backend::flex::FlexTensor;
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{DType, Element, Flex, Shape, TensorData, TensorMetadata};
use rayon::prelude::*;

/// Rows below which a gather or scatter runs on the calling thread (fork cost beats the work).
const PAR_MIN_ROWS: usize = 512;

/// Row block of a parallel gather.
const GATHER_BLOCK: usize = 256;

/// The element types the raw kernels run on; other dtypes take the primitive-op path.
pub(super) trait Real:
    Copy + Default + Send + Sync + std::ops::AddAssign + Element + 'static
{
    /// The view of a contiguous tensor's elements.
    fn view(t: &FlexTensor) -> &[Self];
    /// The elements of a uniquely owned, contiguous tensor at offset 0, for writing.
    fn view_mut(t: &mut FlexTensor) -> &mut [Self];
}

macro_rules! real {
    ($t:ty) => {
        impl Real for $t {
            fn view(t: &FlexTensor) -> &[Self] {
                t.as_slice::<$t>().expect("a contiguous tensor of this dtype")
            }
            fn view_mut(t: &mut FlexTensor) -> &mut [Self] {
                let n = t.shape().num_elements();
                &mut t.storage_mut::<$t>()[..n]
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

/// `t` contiguous, at offset 0 and uniquely owned: safe to write through [`Real::view_mut`].
fn owned(t: FlexTensor) -> FlexTensor {
    if t.is_contiguous() && t.layout().start_offset() == 0 && t.is_unique() {
        t
    } else {
        FlexTensor::from_data(t.into_data())
    }
}

fn zeros<E: Real>(shape: [usize; 2]) -> FlexTensor {
    FlexTensor::zeros(Shape::new(shape), E::dtype())
}

/// `W_k` as a `[C_in, C_out]` view of the contiguous `[K, C_in, C_out]` weight.
fn kernel(weight: &FlexTensor, k: usize) -> FlexTensor {
    let s = weight.shape();
    weight.narrow(0, k, 1).reshape(Shape::new([s[1], s[2]]))
}

fn matmul(a: FlexTensor, b: FlexTensor) -> FlexTensor {
    Flex::float_matmul(a, b)
}

/// A reused `[rows, C]` gather buffer: filled in place, lent to the GEMM as a view.
struct Buffer {
    t: FlexTensor,
    cols: usize,
}

impl Buffer {
    fn new<E: Real>(rows: usize, cols: usize) -> Self {
        Buffer { t: zeros::<E>([rows.max(1), cols]), cols }
    }

    /// Gathers `src`'s rows `idx` into the buffer's first `idx.len()` rows.
    fn gather<E: Real>(&mut self, src: &[E], idx: &[usize]) {
        let c = self.cols;
        // The views lent out earlier are dropped: the storage is ours again, no copy.
        let dst = &mut E::view_mut(&mut self.t)[..idx.len() * c];
        let copy = |dst: &mut [E], idx: &[usize]| {
            for (d, &r) in dst.chunks_exact_mut(c).zip(idx) {
                d.copy_from_slice(&src[r * c..(r + 1) * c]);
            }
        };
        if parallel(idx.len()) {
            dst.par_chunks_mut(GATHER_BLOCK * c)
                .zip(idx.par_chunks(GATHER_BLOCK))
                .for_each(|(d, i)| copy(d, i));
        } else {
            copy(dst, idx);
        }
    }

    /// The first `rows` rows as a tensor sharing the buffer.
    fn view(&self, rows: usize) -> FlexTensor {
        self.t.narrow(0, 0, rows)
    }
}

fn parallel(rows: usize) -> bool {
    rows >= PAR_MIN_ROWS && rayon::current_num_threads() > 1
}

/// `dst[idx[p]] += src[p]` for every row `p` of `src` (`c` columns).
fn scatter_add<E: Real>(dst: &mut [E], c: usize, idx: &[usize], src: &[E]) {
    let add = |dst: &mut [E], base: usize, idx: &[usize], src: &[E]| {
        for (s, &r) in src.chunks_exact(c).zip(idx) {
            let d = &mut dst[(r - base) * c..(r - base + 1) * c];
            for (a, &b) in d.iter_mut().zip(s) {
                *a += b;
            }
        }
    };
    let threads = rayon::current_num_threads();
    if !parallel(idx.len()) || !idx.is_sorted() {
        return add(dst, 0, idx, src);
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
        add(d, base, &idx[p.clone()], &src[p.start * c..p.end * c]);
    });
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
    let mut out = match map.identity {
        Some(k) => owned(matmul(x.clone(), kernel(&weight, k))),
        None => zeros::<E>([num_outputs, cout]),
    };
    let xs = E::view(&x);
    let mut buf = Buffer::new::<E>(map.max_len(), cin);
    for (k, i, o) in map.iter() {
        buf.gather(xs, i);
        let y = matmul(buf.view(i.len()), kernel(&weight, k));
        scatter_add(E::view_mut(&mut out), cout, o, E::view(&y));
    }
    out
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
    let n_in = x.shape()[0];
    let kt = |k: usize| kernel(&weight, k).transpose(0, 1);
    let mut gx = want_x.then(|| match map.identity {
        Some(k) => owned(matmul(g.clone(), kt(k))),
        None => zeros::<E>([n_in, cin]),
    });
    let mut gw = want_w.then(|| vec![E::default(); kv * cin * cout]);
    let block = cin * cout;
    if let (Some(k), Some(gw)) = (map.identity, gw.as_mut()) {
        let d = matmul(x.transpose(0, 1), g.clone());
        gw[k * block..(k + 1) * block].copy_from_slice(E::view(&d));
    }
    let (xs, gs) = (E::view(&x), E::view(&g));
    let mut gbuf = Buffer::new::<E>(map.max_len(), cout);
    let mut xbuf = Buffer::new::<E>(if want_w { map.max_len() } else { 0 }, cin);
    for (k, i, o) in map.iter() {
        gbuf.gather(gs, o);
        if let Some(gx) = gx.as_mut() {
            let d = matmul(gbuf.view(o.len()), kt(k));
            scatter_add(E::view_mut(gx), cin, i, E::view(&d));
        }
        if let Some(gw) = gw.as_mut() {
            xbuf.gather(xs, i);
            let d = matmul(xbuf.view(i.len()).transpose(0, 1), gbuf.view(o.len()));
            gw[k * block..(k + 1) * block].copy_from_slice(E::view(&d));
        }
    }
    let gw = gw.map(|v| FlexTensor::from_data(TensorData::new(v, [kv, cin, cout])));
    (gx, gw)
}
