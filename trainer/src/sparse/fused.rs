//! Sparse convolution as one backend operation with its own backward, so that training does not
//! pay for burn's generic `select` backward (a full-size zero tensor and a full-size
//! accumulation per kernel offset) nor keep every offset's gathered input alive until the
//! backward pass.
//!
//! Forward: `out[out_k] += x[in_k] · W_k` for each listed offset `k` (the identity offset of a
//! submanifold map as a plain product). Backward, with `g = dL/d out`: `dL/dx` accumulates
//! `g[out_k] · W_kᵀ` into one tensor at `in_k`; `dL/dW_k = x[in_k]ᵀ · g[out_k]`, the gather
//! recomputed from the saved input.
//!
//! Both are written once over any backend's primitive operations, so a GPU backend only has to
//! be listed in the `backend_extension` attribute (and given the empty `impl`s of
//! [`SparseConvBackend`] and [`SparseConvGrad`]) to run them. Flex overrides both with kernels on
//! its raw storage (`raw`: reused gather buffers, one GEMM per offset, scatter-add into the
//! output slice), for f32 and f64; other dtypes take the primitive path. Measured against the
//! tensor-op composition in `benches/sparse_conv.rs`.

mod raw;

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::{FloatTensor, IntTensor};
use burn::backend::{Backend, Flex, TensorMetadata, backend_extension};
use burn::tensor::{DType, FloatDType, IndexingUpdateOp, Shape, Slice};

/// The fused sparse convolution as a backend extension.
#[backend_extension(Flex, Autodiff)]
pub trait SparseConvBackend: Backend {
    /// `out = Σ_j scatter_add(outputs[r_j], select(x, inputs[r_j]) · W_{k_j})` over the
    /// offsets `[k_j, start_j, len_j]` of `offsets` (`r_j = start_j..start_j + len_j`), plus
    /// `x · W_identity` when the map has an identity offset.
    ///
    /// # Shapes
    /// - `x` `[N_in, C_in]`, `weight` `[K, C_in, C_out]`, `inputs`, `outputs` `[Σ len_j]`
    /// - output `[num_outputs, C_out]`
    fn sparse_conv_fused(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        inputs: IntTensor<Self>,
        outputs: IntTensor<Self>,
        offsets: Vec<[usize; 3]>,
        identity: Option<usize>,
        num_outputs: usize,
    ) -> FloatTensor<Self> {
        let map = Pairs::<Self> { inputs, outputs, offsets, identity };
        forward::<Self>(x, weight, &map, num_outputs)
    }
}

impl SparseConvBackend for Flex {
    fn sparse_conv_fused(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        inputs: IntTensor<Self>,
        outputs: IntTensor<Self>,
        offsets: Vec<[usize; 3]>,
        identity: Option<usize>,
        num_outputs: usize,
    ) -> FloatTensor<Self> {
        match raw_dtype(&x, &weight) {
            Some(dtype) => {
                let map = raw::Map::new(&inputs, &outputs, &offsets, identity);
                match dtype {
                    RawDType::F32 => raw::forward::<f32>(x, weight, &map, num_outputs),
                    RawDType::F64 => raw::forward::<f64>(x, weight, &map, num_outputs),
                }
            }
            None => {
                let map = Pairs::<Self> { inputs, outputs, offsets, identity };
                forward::<Self>(x, weight, &map, num_outputs)
            }
        }
    }
}

/// The dtypes the raw flex kernels run on.
enum RawDType {
    F32,
    F64,
}

/// Which raw kernel fits `x` and `weight`, if any.
fn raw_dtype(x: &FloatTensor<Flex>, weight: &FloatTensor<Flex>) -> Option<RawDType> {
    match (x.dtype(), weight.dtype()) {
        (DType::F32, DType::F32) => Some(RawDType::F32),
        (DType::F64, DType::F64) => Some(RawDType::F64),
        _ => None,
    }
}

/// The backward of [`SparseConvBackend::sparse_conv_fused`], for the autodiff wrapper: by
/// default written over the backend's primitives; flex overrides it with its raw kernels.
pub trait SparseConvGrad: Backend {
    /// `(dL/dx, dL/dW)` for `g = dL/d out`, each only when wanted.
    fn sparse_conv_fused_grad(
        saved: &SavedConv<Self>,
        g: FloatTensor<Self>,
        want_x: bool,
        want_w: bool,
    ) -> (Option<FloatTensor<Self>>, Option<FloatTensor<Self>>) {
        backward::<Self>(saved, g, want_x, want_w)
    }
}

impl SparseConvGrad for Flex {
    fn sparse_conv_fused_grad(
        s: &SavedConv<Self>,
        g: FloatTensor<Self>,
        want_x: bool,
        want_w: bool,
    ) -> (Option<FloatTensor<Self>>, Option<FloatTensor<Self>>) {
        let Some(dtype) = raw_dtype(&s.x, &s.weight).filter(|_| g.dtype() == s.x.dtype()) else {
            return backward::<Self>(s, g, want_x, want_w);
        };
        let m = &s.map;
        let map = raw::Map::new(&m.inputs, &m.outputs, &m.offsets, m.identity);
        let (x, w) = (s.x.clone(), s.weight.clone());
        match dtype {
            RawDType::F32 => raw::backward::<f32>(x, w, &map, g, want_x, want_w),
            RawDType::F64 => raw::backward::<f64>(x, w, &map, g, want_x, want_w),
        }
    }
}

/// `W_k` as a `[C_in, C_out]` matrix.
fn kernel<B: Backend>(weight: &FloatTensor<B>, k: usize) -> FloatTensor<B> {
    let s = weight.shape();
    let k = k as isize;
    let w = B::float_slice(
        weight.clone(),
        &[Slice::new(k, Some(k + 1), 1), Slice::full(), Slice::full()],
    );
    B::float_reshape(w, Shape::new([s[1], s[2]]))
}

/// The kernel map as the backend sees it.
#[derive(Debug, Clone)]
struct Pairs<B: Backend> {
    inputs: IntTensor<B>,
    outputs: IntTensor<B>,
    /// `[k, start, len]` of each listed offset.
    offsets: Vec<[usize; 3]>,
    identity: Option<usize>,
}

impl<B: Backend> Pairs<B> {
    /// `(k, input rows, output rows)` of each listed offset.
    fn iter(&self) -> impl Iterator<Item = (usize, IntTensor<B>, IntTensor<B>)> + '_ {
        self.offsets.iter().map(|&[k, start, len]| {
            let r = [Slice::new(start as isize, Some((start + len) as isize), 1)];
            (k, B::int_slice(self.inputs.clone(), &r), B::int_slice(self.outputs.clone(), &r))
        })
    }
}

fn forward<B: Backend>(
    x: FloatTensor<B>,
    weight: FloatTensor<B>,
    map: &Pairs<B>,
    num_outputs: usize,
) -> FloatTensor<B> {
    let cout = weight.shape()[2];
    let mut out = match map.identity {
        Some(k) => B::float_matmul(x.clone(), kernel::<B>(&weight, k)),
        None => B::float_zeros(
            Shape::new([num_outputs, cout]),
            &x.device(),
            FloatDType::from(x.dtype()),
        ),
    };
    for (k, i, o) in map.iter() {
        let y = B::float_matmul(B::float_select(x.clone(), 0, i), kernel::<B>(&weight, k));
        // Rows are unique within one offset, and `out` is owned: an in-place accumulation.
        out = B::float_select_assign(out, 0, o, y, IndexingUpdateOp::Add);
    }
    out
}

/// What the backward needs: the inputs (not the gathered rows: they are recomputed).
#[derive(Debug, Clone)]
pub struct SavedConv<B: Backend> {
    x: FloatTensor<B>,
    weight: FloatTensor<B>,
    map: Pairs<B>,
}

/// `(dL/dx, dL/dW)` for `g = dL/d out`.
fn backward<B: Backend>(
    s: &SavedConv<B>,
    g: FloatTensor<B>,
    want_x: bool,
    want_w: bool,
) -> (Option<FloatTensor<B>>, Option<FloatTensor<B>>) {
    let xs = s.x.shape();
    let ws = s.weight.shape();
    let (kv, cin, cout) = (ws[0], ws[1], ws[2]);
    let dtype = FloatDType::from(s.x.dtype());
    let device = s.x.device();
    let kt = |k: usize| B::float_transpose(kernel::<B>(&s.weight, k));
    let mut gw: Vec<Option<FloatTensor<B>>> = vec![None; kv];
    let mut gx = want_x.then(|| match s.map.identity {
        Some(k) => B::float_matmul(g.clone(), kt(k)),
        None => B::float_zeros(Shape::new([xs[0], cin]), &device, dtype),
    });
    if let (Some(k), true) = (s.map.identity, want_w) {
        gw[k] = Some(B::float_matmul(B::float_transpose(s.x.clone()), g.clone()));
    }
    for (k, i, o) in s.map.iter() {
        let gy = B::float_select(g.clone(), 0, o);
        if want_w {
            let xk = B::float_select(s.x.clone(), 0, i.clone());
            gw[k] = Some(B::float_matmul(B::float_transpose(xk), gy.clone()));
        }
        if let Some(acc) = gx.take() {
            let d = B::float_matmul(gy, kt(k));
            gx = Some(B::float_select_assign(acc, 0, i, d, IndexingUpdateOp::Add));
        }
    }
    let gw = want_w.then(|| {
        let slices = gw
            .into_iter()
            .map(|m| {
                let m =
                    m.unwrap_or_else(|| B::float_zeros(Shape::new([cin, cout]), &device, dtype));
                B::float_reshape(m, Shape::new([1, cin, cout]))
            })
            .collect();
        B::float_cat(slices, 0)
    });
    (gx, gw)
}

#[derive(Debug)]
struct SparseConvBackward;

impl<B: Backend + SparseConvGrad> Backward<B, 2> for SparseConvBackward {
    type State = SavedConv<B>;

    fn backward(
        self,
        ops: Ops<Self::State, 2>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [node_x, node_w] = ops.parents;
        let g = grads.consume::<B>(&ops.node);
        let (gx, gw) = B::sparse_conv_fused_grad(&ops.state, g, node_x.is_some(), node_w.is_some());
        if let (Some(node), Some(gx)) = (node_x, gx) {
            grads.register::<B>(node.id, gx);
        }
        if let (Some(node), Some(gw)) = (node_w, gw) {
            grads.register::<B>(node.id, gw);
        }
    }
}

impl<B: Backend + SparseConvBackend + SparseConvGrad, C: CheckpointStrategy> SparseConvBackend
    for Autodiff<B, C>
{
    fn sparse_conv_fused(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        inputs: IntTensor<Self>,
        outputs: IntTensor<Self>,
        offsets: Vec<[usize; 3]>,
        identity: Option<usize>,
        num_outputs: usize,
    ) -> FloatTensor<Self> {
        match SparseConvBackward.prepare::<C>([x.node(), weight.node()]).compute_bound().stateful()
        {
            OpsKind::Tracked(prep) => {
                let saved = SavedConv::<B> {
                    x: x.primitive().clone(),
                    weight: weight.primitive().clone(),
                    map: Pairs {
                        inputs: inputs.clone(),
                        outputs: outputs.clone(),
                        offsets: offsets.clone(),
                        identity,
                    },
                };
                let out = B::sparse_conv_fused(
                    x.into_primitive(),
                    weight.into_primitive(),
                    inputs,
                    outputs,
                    offsets,
                    identity,
                    num_outputs,
                );
                prep.finish(saved, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::sparse_conv_fused(
                x.into_primitive(),
                weight.into_primitive(),
                inputs,
                outputs,
                offsets,
                identity,
                num_outputs,
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sparse::testing::max_rel;
    use burn::backend::flex::FlexTensor;
    use burn::tensor::TensorData;
    use lidar::rng::SplitMix64;

    /// A random kernel map: per offset a random number of pairs, each offset's output rows
    /// unique; `ascending` lists pairs in ascending row order (the data layer's invariant, the
    /// parallel scatter path), otherwise in random order (the one-thread fallback).
    struct RandomMap {
        inputs: Vec<i32>,
        outputs: Vec<i32>,
        offsets: Vec<[usize; 3]>,
        identity: Option<usize>,
    }

    fn random_map(
        rng: &mut SplitMix64,
        n: [usize; 2],
        kv: usize,
        identity: bool,
        ascending: bool,
    ) -> RandomMap {
        let [n_in, n_out] = n;
        let (mut inputs, mut outputs, mut offsets) = (Vec::new(), Vec::new(), Vec::new());
        let identity = identity.then_some(kv / 2);
        for k in (0..kv).filter(|&k| Some(k) != identity) {
            let len = rng.below(n_in.min(n_out) as u64 + 1) as usize;
            if len == 0 {
                continue;
            }
            let mut pick = |n: usize| {
                let mut rows: Vec<i32> = (0..n as i32).collect();
                rng.shuffle(&mut rows);
                rows.truncate(len);
                rows.sort_unstable();
                rows
            };
            let (i, mut o) = (pick(n_in), pick(n_out));
            if !ascending {
                rng.shuffle(&mut o);
            }
            offsets.push([k, inputs.len(), len]);
            inputs.extend(i);
            outputs.extend(o);
        }
        RandomMap { inputs, outputs, offsets, identity }
    }

    fn float(v: Vec<f32>, shape: &[usize]) -> FlexTensor {
        FlexTensor::from_data(TensorData::new(v, shape.to_vec()))
    }

    fn int(v: &[i32]) -> FlexTensor {
        FlexTensor::from_data(TensorData::new(v.to_vec(), [v.len()]))
    }

    fn host(t: FlexTensor) -> Vec<f32> {
        t.into_data().try_into_vec::<f32>().expect("f32 tensor")
    }

    fn randoms(rng: &mut SplitMix64, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.range_f64(-1.0, 1.0) as f32).collect()
    }

    /// The raw flex kernels (forward, dL/dx, dL/dW) equal the same sums over burn primitives
    /// (the generic `forward` / `backward`) to 1e-6 on random maps, with and without an identity
    /// offset, ascending and shuffled pairs, and give bit-identical results at 1 and 2 threads.
    #[test]
    fn raw_kernels_equal_the_primitive_reference_at_one_and_two_threads() {
        let mut rng = SplitMix64::new(21);
        let cases = [
            ([700, 700], 27, true, true, (16, 24)),
            ([900, 300], 8, false, true, (8, 16)),
            ([300, 900], 8, false, true, (16, 8)),
            ([800, 800], 27, true, false, (12, 12)),
            ([5, 7], 27, false, false, (3, 2)),
            // The compile-time row widths 32, 48 and 64, and products big enough for the GEMM
            // to split over threads.
            ([3000, 3000], 27, true, true, (64, 48)),
            ([2500, 1200], 8, false, true, (32, 64)),
        ];
        for (n, kv, identity, ascending, (cin, cout)) in cases {
            let m = random_map(&mut rng, n, kv, identity, ascending);
            let n_out = n[1];
            let x = randoms(&mut rng, n[0] * cin);
            let w = randoms(&mut rng, kv * cin * cout);
            let g = randoms(&mut rng, n_out * cout);
            let saved = SavedConv::<Flex> {
                x: float(x, &[n[0], cin]),
                weight: float(w, &[kv, cin, cout]),
                map: Pairs {
                    inputs: int(&m.inputs),
                    outputs: int(&m.outputs),
                    offsets: m.offsets.clone(),
                    identity: m.identity,
                },
            };
            let want_y =
                host(forward::<Flex>(saved.x.clone(), saved.weight.clone(), &saved.map, n_out));
            let (want_gx, want_gw) =
                backward::<Flex>(&saved, float(g.clone(), &[n_out, cout]), true, true);
            let (want_gx, want_gw) = (host(want_gx.expect("dL/dx")), host(want_gw.expect("dL/dW")));
            let run = || {
                let y = <Flex as SparseConvBackend>::sparse_conv_fused(
                    saved.x.clone(),
                    saved.weight.clone(),
                    saved.map.inputs.clone(),
                    saved.map.outputs.clone(),
                    saved.map.offsets.clone(),
                    saved.map.identity,
                    n_out,
                );
                let (gx, gw) = Flex::sparse_conv_fused_grad(
                    &saved,
                    float(g.clone(), &[n_out, cout]),
                    true,
                    true,
                );
                (host(y), host(gx.expect("dL/dx")), host(gw.expect("dL/dW")))
            };
            let pool = |t| rayon::ThreadPoolBuilder::new().num_threads(t).build().expect("pool");
            let one = pool(1).install(run);
            let two = pool(2).install(run);
            assert_eq!(one, two, "{n:?}: 1 and 2 threads differ");
            let (y, gx, gw) = one;
            let tag = format!("{n:?} k{kv} identity {identity} ascending {ascending}");
            assert!(want_y.iter().any(|v| *v != 0.0), "{tag}: trivial case");
            assert!(max_rel(&y, &want_y) <= 1e-6, "{tag}: forward {}", max_rel(&y, &want_y));
            assert!(max_rel(&gx, &want_gx) <= 1e-6, "{tag}: dL/dx {}", max_rel(&gx, &want_gx));
            assert!(max_rel(&gw, &want_gw) <= 1e-6, "{tag}: dL/dW {}", max_rel(&gw, &want_gw));
        }
    }

    /// Only one gradient wanted: the raw backward returns exactly that one.
    #[test]
    fn raw_backward_returns_only_the_wanted_gradients() {
        let mut rng = SplitMix64::new(5);
        let m = random_map(&mut rng, [40, 40], 27, true, true);
        let saved = SavedConv::<Flex> {
            x: float(randoms(&mut rng, 40 * 4), &[40, 4]),
            weight: float(randoms(&mut rng, 27 * 4 * 3), &[27, 4, 3]),
            map: Pairs {
                inputs: int(&m.inputs),
                outputs: int(&m.outputs),
                offsets: m.offsets,
                identity: m.identity,
            },
        };
        let g = float(randoms(&mut rng, 40 * 3), &[40, 3]);
        for (want_x, want_w) in [(true, false), (false, true)] {
            let (gx, gw) = Flex::sparse_conv_fused_grad(&saved, g.clone(), want_x, want_w);
            assert_eq!((gx.is_some(), gw.is_some()), (want_x, want_w));
        }
    }
}
