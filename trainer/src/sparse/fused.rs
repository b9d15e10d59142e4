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
//! be listed in the `backend_extension` attribute (and given the empty `impl`) to run them.
//! Measured against the tensor-op composition in `benches/sparse_conv.rs`.

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::{FloatTensor, IntTensor};
use burn::backend::{Backend, Flex, TensorMetadata, backend_extension};
use burn::tensor::{FloatDType, IndexingUpdateOp, Shape, Slice};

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

impl SparseConvBackend for Flex {}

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
struct Saved<B: Backend> {
    x: FloatTensor<B>,
    weight: FloatTensor<B>,
    map: Pairs<B>,
}

/// `(dL/dx, dL/dW)` for `g = dL/d out`.
fn backward<B: Backend>(
    s: &Saved<B>,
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

impl<B: Backend> Backward<B, 2> for SparseConvBackward {
    type State = Saved<B>;

    fn backward(
        self,
        ops: Ops<Self::State, 2>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [node_x, node_w] = ops.parents;
        let g = grads.consume::<B>(&ops.node);
        let (gx, gw) = backward::<B>(&ops.state, g, node_x.is_some(), node_w.is_some());
        if let (Some(node), Some(gx)) = (node_x, gx) {
            grads.register::<B>(node.id, gx);
        }
        if let (Some(node), Some(gw)) = (node_w, gw) {
            grads.register::<B>(node.id, gw);
        }
    }
}

impl<B: Backend + SparseConvBackend, C: CheckpointStrategy> SparseConvBackend for Autodiff<B, C> {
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
                let saved = Saved::<B> {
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
