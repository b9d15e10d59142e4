//! Training-mode batch norm over the rows of a `[N, C]` feature matrix as one backend operation
//! with its own backward.
//!
//! burn's generic `batch_norm_train` (what flex runs) transposes the features to `[C, N]` twice
//! in the forward and three times in the backward before reducing, and records the rest as
//! separate broadcast operations: about a fifth of a paper-size training step in a profile.
//! On flex, f32 features are normalised here in two passes over the contiguous rows instead:
//! the moments (row blocks of a fixed size summed in f64 in block order, so the result does not
//! depend on the thread count), then the affine map. The backward is the closed form
//! `dx = γ / σ · (g − mean(g) − x̂ · mean(g ⊙ x̂))`, `dγ = Σ g ⊙ x̂`, `dβ = Σ g`, with
//! `x̂ = (x − μ) / σ` and `σ = sqrt(var + ε)` of the batch. Other dtypes and backends take
//! burn's own `batch_norm` / `batch_norm_train_backward`. Measured: the paper-size step went
//! 3.68 → 3.36 s (median, one thread); the small size did not move (BENCHMARKS.md).

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{
    AutodiffBackend, Backend, DType, Flex, TensorData, TensorMetadata, backend_extension,
};
use burn::tensor::{Shape, Slice};
use rayon::prelude::*;

/// Rows per block of the moment and gradient sums: fixed, so that the sums are the same at any
/// thread count.
const BLOCK_ROWS: usize = 1024;

/// Batch norm over rows as a backend extension.
#[backend_extension(Flex, Autodiff)]
pub trait RowNormBackend: Backend {
    /// The batch moments of `x` `[N, C]` over its rows: `[2, C]`, row 0 the mean, row 1 the
    /// biased variance. Not differentiated (the running statistics take it detached).
    fn row_moments(x: FloatTensor<Self>) -> FloatTensor<Self> {
        generic_moments::<Self>(x)
    }

    /// `(x − μ) / sqrt(var + ε) · γ + β` with `moments = row_moments(x)`; differentiated with
    /// respect to `x` (through the batch statistics too), `gamma` and `beta`.
    ///
    /// # Shapes
    /// - `x` `[N, C]`, `gamma`, `beta` `[C]`, `moments` `[2, C]`; output `[N, C]`
    fn row_batch_norm(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        generic_norm::<Self>(x, gamma, beta, moments, epsilon)
    }
}

/// The backward of [`RowNormBackend::row_batch_norm`]: `(dx, dγ, dβ)` for `g = dL/d out`.
pub trait RowNormGrad: Backend {
    /// By default burn's own `batch_norm_train_backward`; flex f32 overrides it.
    fn row_batch_norm_grad(
        saved: &SavedNorm<Self>,
        g: FloatTensor<Self>,
    ) -> [FloatTensor<Self>; 3] {
        generic_grad::<Self>(saved, g)
    }
}

/// What the backward needs.
#[derive(Debug, Clone)]
pub struct SavedNorm<B: Backend> {
    x: FloatTensor<B>,
    gamma: FloatTensor<B>,
    moments: FloatTensor<B>,
    epsilon: f64,
}

fn split_moments<B: Backend>(moments: FloatTensor<B>) -> (FloatTensor<B>, FloatTensor<B>) {
    let c = moments.shape()[1];
    let row = |r: usize| {
        let rows = Slice::new(r as isize, Some(r as isize + 1), 1);
        B::float_reshape(B::float_slice(moments.clone(), &[rows, Slice::full()]), Shape::new([c]))
    };
    (row(0), row(1))
}

fn generic_moments<B: Backend>(x: FloatTensor<B>) -> FloatTensor<B> {
    let mean = B::float_mean_dim(x.clone(), 0);
    let centred = B::float_sub(x, mean.clone());
    let var = B::float_mean_dim(B::float_mul(centred.clone(), centred), 0);
    B::float_cat(vec![mean, var], 0)
}

fn generic_norm<B: Backend>(
    x: FloatTensor<B>,
    gamma: FloatTensor<B>,
    beta: FloatTensor<B>,
    moments: FloatTensor<B>,
    epsilon: f64,
) -> FloatTensor<B> {
    let (mean, var) = split_moments::<B>(moments);
    B::batch_norm(x, gamma, beta, mean, var, epsilon)
}

fn generic_grad<B: Backend>(s: &SavedNorm<B>, g: FloatTensor<B>) -> [FloatTensor<B>; 3] {
    let (mean, var) = split_moments::<B>(s.moments.clone());
    let r = B::batch_norm_train_backward(s.x.clone(), s.gamma.clone(), mean, var, s.epsilon, g);
    [r.x_grad, r.gamma_grad, r.beta_grad]
}

/// The elements of a contiguous f32 tensor, if it is one (else the generic path runs).
fn f32_rows(t: &FlexTensor) -> Option<FlexTensor> {
    (t.dtype() == DType::F32).then(|| if t.is_contiguous() { t.clone() } else { t.to_contiguous() })
}

fn view(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().expect("a contiguous f32 tensor")
}

fn tensor(v: Vec<f32>, shape: [usize; 2]) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(v, shape))
}

/// Per-channel sums over the rows of `x` `[n, c]` (and `y`, same shape, or `x` again) of
/// `f(x, y, j)`, in f64: blocks of [`BLOCK_ROWS`] rows in parallel, added in block order. The
/// inner loop runs over one contiguous row, so it vectorises.
fn column_sums(
    x: &[f32],
    y: &[f32],
    c: usize,
    f: impl Fn(f64, f64, usize) -> f64 + Sync,
) -> Vec<f64> {
    let blocks: Vec<Vec<f64>> = x
        .par_chunks(BLOCK_ROWS * c)
        .zip(y.par_chunks(BLOCK_ROWS * c))
        .map(|(x, y)| {
            let mut acc = vec![0.0f64; c];
            for (x, y) in x.chunks_exact(c).zip(y.chunks_exact(c)) {
                for (j, ((a, &x), &y)) in acc.iter_mut().zip(x).zip(y).enumerate() {
                    *a += f(f64::from(x), f64::from(y), j);
                }
            }
            acc
        })
        .collect();
    let mut total = vec![0.0f64; c];
    for block in blocks {
        total.iter_mut().zip(block).for_each(|(t, b)| *t += b);
    }
    total
}

impl RowNormBackend for Flex {
    fn row_moments(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let Some(x) = f32_rows(&x) else { return generic_moments::<Self>(x) };
        let [n, c] = [x.shape()[0], x.shape()[1]];
        let xs = view(&x);
        let inv_n = 1.0 / n as f64;
        let sum = column_sums(xs, xs, c, |x, _, _| x);
        let mean: Vec<f64> = sum.iter().map(|s| s * inv_n).collect();
        let squares = column_sums(xs, xs, c, |x, _, j| (x - mean[j]) * (x - mean[j]));
        let var = squares.iter().map(|s| s * inv_n);
        tensor(mean.iter().copied().chain(var).map(|v| v as f32).collect(), [2, c])
    }

    fn row_batch_norm(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        let (Some(xr), Some(gr), Some(br), Some(mr)) =
            (f32_rows(&x), f32_rows(&gamma), f32_rows(&beta), f32_rows(&moments))
        else {
            return generic_norm::<Self>(x, gamma, beta, moments, epsilon);
        };
        let [n, c] = [xr.shape()[0], xr.shape()[1]];
        let (gamma, beta, m) = (view(&gr), view(&br), view(&mr));
        // out = (x − μ) · scale + β, per channel (centred: x · scale + shift would cancel).
        let scale: Vec<f32> =
            (0..c).map(|j| gamma[j] / (f64::from(m[c + j]) + epsilon).sqrt() as f32).collect();
        let mu = &m[..c];
        let mut out = vec![0.0f32; n * c];
        out.par_chunks_mut(BLOCK_ROWS * c).zip(view(&xr).par_chunks(BLOCK_ROWS * c)).for_each(
            |(o, x)| {
                for (o, x) in o.chunks_exact_mut(c).zip(x.chunks_exact(c)) {
                    for j in 0..c {
                        o[j] = (x[j] - mu[j]) * scale[j] + beta[j];
                    }
                }
            },
        );
        tensor(out, [n, c])
    }
}

impl RowNormGrad for Flex {
    fn row_batch_norm_grad(s: &SavedNorm<Self>, g: FloatTensor<Self>) -> [FloatTensor<Self>; 3] {
        let (Some(xr), Some(gr), Some(mr), Some(gg)) =
            (f32_rows(&s.x), f32_rows(&s.gamma), f32_rows(&s.moments), f32_rows(&g))
        else {
            return generic_grad::<Self>(s, g);
        };
        let [n, c] = [xr.shape()[0], xr.shape()[1]];
        let (xs, gamma, m, gs) = (view(&xr), view(&gr), view(&mr), view(&gg));
        let inv_std: Vec<f64> =
            (0..c).map(|j| 1.0 / (f64::from(m[c + j]) + s.epsilon).sqrt()).collect();
        let mean: Vec<f64> = (0..c).map(|j| f64::from(m[j])).collect();
        // Σ g (dβ) and Σ g ⊙ x̂ (dγ) per channel.
        let dbeta = column_sums(gs, gs, c, |g, _, _| g);
        let dgamma = column_sums(gs, xs, c, |g, x, j| g * (x - mean[j]) * inv_std[j]);
        let inv_n = 1.0 / n as f64;
        // dx = a · ((g − mean(g)) − (x − μ) · s) per channel, with a = γ/σ and
        // s = mean(g ⊙ x̂)/σ: centred and in f64, since the two terms nearly cancel when a
        // channel's variance is small against ε (an f32 `a·g + b·x + d` lost 4 digits there).
        let per_channel = |f: &dyn Fn(usize) -> f64| (0..c).map(f).collect::<Vec<f64>>();
        let a = per_channel(&|j| f64::from(gamma[j]) * inv_std[j]);
        let mean_g = per_channel(&|j| dbeta[j] * inv_n);
        let s = per_channel(&|j| dgamma[j] * inv_n * inv_std[j]);
        let mut dx = vec![0.0f32; n * c];
        dx.par_chunks_mut(BLOCK_ROWS * c)
            .zip(xs.par_chunks(BLOCK_ROWS * c).zip(gs.par_chunks(BLOCK_ROWS * c)))
            .for_each(|(o, (x, g))| {
                for ((o, x), g) in
                    o.chunks_exact_mut(c).zip(x.chunks_exact(c)).zip(g.chunks_exact(c))
                {
                    for j in 0..c {
                        let centred =
                            f64::from(g[j]) - mean_g[j] - (f64::from(x[j]) - mean[j]) * s[j];
                        o[j] = (a[j] * centred) as f32;
                    }
                }
            });
        let row = |v: &Vec<f64>| {
            tensor(v.iter().map(|&v| v as f32).collect(), [1, c]).reshape(Shape::new([c]))
        };
        [tensor(dx, [n, c]), row(&dgamma), row(&dbeta)]
    }
}

#[derive(Debug)]
struct RowNormBackward;

impl<B: Backend + RowNormGrad> Backward<B, 3> for RowNormBackward {
    type State = SavedNorm<B>;

    fn backward(
        self,
        ops: Ops<Self::State, 3>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let g = grads.consume::<B>(&ops.node);
        let wanted = B::row_batch_norm_grad(&ops.state, g);
        for (node, grad) in ops.parents.into_iter().zip(wanted) {
            if let Some(node) = node {
                grads.register::<B>(node.id, grad);
            }
        }
    }
}

impl<B: Backend + RowNormBackend + RowNormGrad, C: CheckpointStrategy> RowNormBackend
    for Autodiff<B, C>
{
    fn row_moments(x: FloatTensor<Self>) -> FloatTensor<Self> {
        // Statistics for the running averages: not part of the graph.
        <Self as AutodiffBackend>::from_inner(B::row_moments(x.into_primitive()))
    }

    fn row_batch_norm(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        let moments = moments.into_primitive();
        let prepared = RowNormBackward
            .prepare::<C>([x.node(), gamma.node(), beta.node()])
            .compute_bound()
            .stateful();
        match prepared {
            OpsKind::Tracked(prep) => {
                let saved = SavedNorm::<B> {
                    x: x.primitive().clone(),
                    gamma: gamma.primitive().clone(),
                    moments: moments.clone(),
                    epsilon,
                };
                let out = B::row_batch_norm(
                    x.into_primitive(),
                    gamma.into_primitive(),
                    beta.into_primitive(),
                    moments,
                    epsilon,
                );
                prep.finish(saved, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::row_batch_norm(
                x.into_primitive(),
                gamma.into_primitive(),
                beta.into_primitive(),
                moments,
                epsilon,
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sparse::testing::max_rel;
    use burn::backend::ops::ModuleOps;
    use burn::tensor::module::batch_norm_train;
    use burn::tensor::{Device, Tensor};
    use lidar::rng::SplitMix64;

    fn randoms(rng: &mut SplitMix64, n: usize, lo: f64, hi: f64) -> Vec<f32> {
        (0..n).map(|_| rng.range_f64(lo, hi) as f32).collect()
    }

    fn host(t: FlexTensor) -> Vec<f32> {
        t.into_data().try_into_vec::<f32>().expect("f32 tensor")
    }

    /// Batch norm and its gradients in f64 by the textbook formulas, row by row:
    /// `(moments, y, [dx, dγ, dβ])`.
    fn reference(
        x: &[f32],
        gamma: &[f32],
        beta: &[f32],
        g: &[f32],
        c: usize,
        eps: f64,
    ) -> (Vec<f32>, Vec<f32>, [Vec<f32>; 3]) {
        let n = x.len() / c;
        let at = |v: &[f32], r: usize, j: usize| f64::from(v[r * c + j]);
        let (mut moments, mut y, mut dx) = (vec![0.0; 2 * c], vec![0.0; n * c], vec![0.0; n * c]);
        let (mut dgamma, mut dbeta) = (vec![0.0; c], vec![0.0; c]);
        for j in 0..c {
            let mean = (0..n).map(|r| at(x, r, j)).sum::<f64>() / n as f64;
            let var = (0..n).map(|r| (at(x, r, j) - mean).powi(2)).sum::<f64>() / n as f64;
            let sd = (var + eps).sqrt();
            let xhat = |r: usize| (at(x, r, j) - mean) / sd;
            let sum_g: f64 = (0..n).map(|r| at(g, r, j)).sum();
            let sum_gx: f64 = (0..n).map(|r| at(g, r, j) * xhat(r)).sum();
            for r in 0..n {
                y[r * c + j] = (xhat(r) * f64::from(gamma[j]) + f64::from(beta[j])) as f32;
                let d = at(g, r, j) - sum_g / n as f64 - xhat(r) * sum_gx / n as f64;
                dx[r * c + j] = (f64::from(gamma[j]) / sd * d) as f32;
            }
            (moments[j], moments[c + j]) = (mean as f32, var as f32);
            (dgamma[j], dbeta[j]) = (sum_gx as f32, sum_g as f32);
        }
        (moments, y, [dx, dgamma, dbeta])
    }

    /// The flex kernels (moments, forward, backward) equal an f64 reference to 1e-5 and burn's
    /// generic batch norm and its backward to 1e-4 (its sums are f32: off by about 1e-5 at an
    /// offset mean) — on shapes below, at and across the block size — and give bit-identical
    /// results at 1 and 2 threads.
    #[test]
    fn flex_kernels_equal_burns_batch_norm_at_one_and_two_threads() {
        let mut rng = SplitMix64::new(8);
        for (n, c, centre) in [(2, 1, 0.0), (7, 3, 5.0), (1024, 16, -3.0), (3001, 24, 100.0)] {
            // Two rows: fixed, well apart (two random values can fall so close that the f32 mean
            // alone, stored in the moments as burn stores it, is off by 1e-4 of their distance).
            let x = match n {
                2 => vec![centre as f32 + 0.75, centre as f32 - 1.25],
                _ => randoms(&mut rng, n * c, centre - 2.0, centre + 2.0),
            };
            let gamma = randoms(&mut rng, c, 0.5, 1.5);
            let beta = randoms(&mut rng, c, -1.0, 1.0);
            let g = randoms(&mut rng, n * c, -1.0, 1.0);
            let eps = 1e-5;
            let exact = reference(&x, &gamma, &beta, &g, c, eps);
            let x = tensor(x, [n, c]);
            let vector = |v: &[f32]| FlexTensor::from_data(TensorData::new(v.to_vec(), [c]));
            let (gamma, beta) = (vector(&gamma), vector(&beta));
            let g = tensor(g, [n, c]);
            let reference = Flex::batch_norm_train(x.clone(), gamma.clone(), beta.clone(), eps);
            let want_moments: Vec<f32> = host(reference.mean.clone())
                .into_iter()
                .chain(host(reference.variance.clone()))
                .collect();
            let want_y = host(reference.output);
            let want_grad = Flex::batch_norm_train_backward(
                x.clone(),
                gamma.clone(),
                reference.mean,
                reference.variance,
                eps,
                g.clone(),
            );
            let want_grad =
                [host(want_grad.x_grad), host(want_grad.gamma_grad), host(want_grad.beta_grad)];
            let run = || {
                let moments = <Flex as RowNormBackend>::row_moments(x.clone());
                let y = <Flex as RowNormBackend>::row_batch_norm(
                    x.clone(),
                    gamma.clone(),
                    beta.clone(),
                    moments.clone(),
                    eps,
                );
                let saved = SavedNorm::<Flex> {
                    x: x.clone(),
                    gamma: gamma.clone(),
                    moments: moments.clone(),
                    epsilon: eps,
                };
                let grad = Flex::row_batch_norm_grad(&saved, g.clone()).map(host);
                (host(moments), host(y), grad)
            };
            let pool = |t| rayon::ThreadPoolBuilder::new().num_threads(t).build().expect("pool");
            let one = pool(1).install(run);
            let two = pool(2).install(run);
            assert_eq!(one, two, "n {n}: 1 and 2 threads differ");
            let (moments, y, grad) = one;
            let tag = format!("n {n} c {c}");
            let close = |name: &str, got: &[f32], exact: &[f32], burn: &[f32]| {
                let (e, b) = (max_rel(got, exact), max_rel(got, burn));
                assert!(e <= 1e-5, "{tag}: {name} off the f64 reference by {e}");
                assert!(b <= 1e-4, "{tag}: {name} off burn's by {b}");
            };
            close("moments", &moments, &exact.0, &want_moments);
            close("output", &y, &exact.1, &want_y);
            for (k, name) in ["dx", "dgamma", "dbeta"].iter().enumerate() {
                close(name, &grad[k], &exact.2[k], &want_grad[k]);
            }
        }
    }

    /// Through autodiff: the fused op's gradients of `Σ y ⊙ r` with respect to x, γ and β equal
    /// those of burn's `batch_norm_train`, and untracked (no gradient wanted) it still runs.
    #[test]
    fn autodiff_gradients_equal_burns_batch_norm() {
        let device = Device::flex().autodiff();
        let mut rng = SplitMix64::new(3);
        let (n, c) = (300, 5);
        let data = randoms(&mut rng, n * c, -2.0, 4.0);
        let r = Tensor::<2>::from_data(
            TensorData::new(randoms(&mut rng, n * c, -1.0, 1.0), [n, c]),
            &device,
        );
        let grads = |fused: bool| {
            let x = Tensor::<2>::from_data(TensorData::new(data.clone(), [n, c]), &device)
                .require_grad();
            let gamma = Tensor::<1>::from_data(TensorData::new(vec![1.5f32; c], [c]), &device)
                .require_grad();
            let beta = Tensor::<1>::from_data(TensorData::new(vec![0.2f32; c], [c]), &device)
                .require_grad();
            let y = if fused {
                let moments = <burn::backend::Dispatch as RowNormBackend>::row_moments(
                    x.clone().into_dispatch(),
                );
                Tensor::<2>::from_dispatch(
                    <burn::backend::Dispatch as RowNormBackend>::row_batch_norm(
                        x.clone().into_dispatch(),
                        gamma.clone().into_dispatch(),
                        beta.clone().into_dispatch(),
                        moments,
                        1e-5,
                    ),
                )
            } else {
                batch_norm_train(x.clone(), gamma.clone(), beta.clone(), 1e-5).output
            };
            let g = (y * r.clone()).sum().backward();
            let v = |t: Option<Tensor<2>>| {
                t.expect("a gradient").into_data().try_to_vec::<f32>().expect("f32")
            };
            [
                v(x.grad(&g)),
                v(gamma.grad(&g).map(|t| t.unsqueeze())),
                v(beta.grad(&g).map(|t| t.unsqueeze())),
            ]
        };
        let (fused, reference) = (grads(true), grads(false));
        for (name, (a, b)) in ["dx", "dgamma", "dbeta"].iter().zip(fused.iter().zip(&reference)) {
            assert!(b.iter().any(|v| *v != 0.0), "{name}: trivial");
            assert!(max_rel(a, b) <= 1e-5, "{name}: {}", max_rel(a, b));
        }
    }
}
