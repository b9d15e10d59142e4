//! Sparse convolution as gather–GEMM–scatter over a [`DeviceMap`]:
//! `out[out_rows_k] += in[in_rows_k] · W_k` for every kernel offset `k`.
//!
//! One operation covers the three kinds MinkUNet needs; the map decides which it is:
//! submanifold (3³, 5³: output set = input set), stride-2 down-sampling (2³ map to the coarse
//! set) and transposed up-sampling (the transpose of a down map, back to the fine set). A 1×1×1
//! convolution is a plain matrix product and needs no map ([`SparseConv::forward_pointwise`]).
//!
//! On flex the convolution is one fused backend operation with a hand-written backward
//! (`fused`); elsewhere it is composed from burn tensor operations and burn's own backward
//! passes. The weight is one `[K, C_in, C_out]` parameter (the MinkowskiEngine kernel layout).

use std::sync::Arc;

use burn::backend::Dispatch;
use burn::module::{Module, Param};
use burn::tensor::{Device, IndexingUpdateOp, Tensor};

use super::error::SparseError;
use super::fused::SparseConvBackend;
use super::init::{kaiming_normal_fan_out, param};
use super::map::DeviceMap;
use super::tensor::SparseTensor;
use lidar::kernel_map::Coord;
use lidar::rng::SplitMix64;

/// The features of a sparse convolution: `out[o] = Σ_k Σ_{(i, o) ∈ pairs_k} feats[i] · W_k`.
///
/// On the flex backend this is the fused operation with its own backward
/// ([`super::fused::SparseConvBackend`]); on any other backend, the same sum composed from burn
/// tensor operations ([`sparse_conv_composed`]).
///
/// # Shapes
/// - `feats`: `[map.num_inputs(), C_in]`
/// - `weight`: `[map.kernel_volume(), C_in, C_out]`
/// - output: `[map.num_outputs(), C_out]`
pub fn sparse_conv(
    feats: Tensor<2>,
    weight: Tensor<3>,
    map: &DeviceMap,
) -> Result<Tensor<2>, SparseError> {
    check_shapes(&feats, &weight, map)?;
    if runs_fused(&feats.device()) {
        let out = <Dispatch as SparseConvBackend>::sparse_conv_fused(
            feats.into_dispatch(),
            weight.into_dispatch(),
            map.inputs().clone().into_dispatch(),
            map.outputs().clone().into_dispatch(),
            map.offsets().iter().map(|p| [p.k, p.start, p.len]).collect(),
            map.identity(),
            map.num_outputs(),
        );
        Ok(Tensor::from_dispatch(out))
    } else {
        sparse_conv_composed(feats, weight, map)
    }
}

/// Whether [`sparse_conv`] runs the fused operation on `device` (the backends listed in
/// [`SparseConvBackend`]'s extension attribute: flex, with or without autodiff).
pub fn runs_fused(device: &Device) -> bool {
    // Device equality compares the hardware and ignores autodiff.
    *device == Device::flex()
}

/// [`sparse_conv`] composed from burn tensor operations (`select`, `matmul`,
/// `select_assign(Add)`), differentiated by burn's own backward passes. Runs on every backend;
/// slower to train than the fused operation (see `benches/sparse_conv.rs`).
pub fn sparse_conv_composed(
    feats: Tensor<2>,
    weight: Tensor<3>,
    map: &DeviceMap,
) -> Result<Tensor<2>, SparseError> {
    check_shapes(&feats, &weight, map)?;
    let [_, cin] = feats.dims();
    let [_, _, cout] = weight.dims();
    let w = |k: usize| weight.clone().narrow(0, k, 1).reshape([cin, cout]);
    // The identity offset (a submanifold centre) starts the sum as a dense product.
    let mut out = match map.identity() {
        Some(k) => feats.clone().matmul(w(k)),
        None => Tensor::zeros([map.num_outputs(), cout], (&feats.device(), feats.dtype())),
    };
    for pairs in map.offsets() {
        let y = feats.clone().select(0, map.input_rows(pairs)).matmul(w(pairs.k));
        out = out.select_assign(0, map.output_rows(pairs), y, IndexingUpdateOp::Add);
    }
    Ok(out)
}

/// Checks that features, weight and map fit together.
fn check_shapes(feats: &Tensor<2>, weight: &Tensor<3>, map: &DeviceMap) -> Result<(), SparseError> {
    let [rows, cin] = feats.dims();
    let [kv, wcin, _] = weight.dims();
    if rows != map.num_inputs() {
        return Err(SparseError::Rows { op: "sparse conv", expected: map.num_inputs(), got: rows });
    }
    if kv != map.kernel_volume() {
        return Err(SparseError::KernelVolume {
            op: "sparse conv",
            expected: kv,
            got: map.kernel_volume(),
        });
    }
    if wcin != cin {
        return Err(SparseError::Channels { op: "sparse conv", expected: wcin, got: cin });
    }
    Ok(())
}

/// The gradients of [`sparse_conv`] by hand, for `grad_out = dL/d out`: `dL/dx` scatters
/// `grad_out[out_rows_k] · W_kᵀ` back to `in_rows_k` into one accumulator, and `dL/dW_k =
/// x[in_rows_k]ᵀ · grad_out[out_rows_k]`. Plain tensor ops, no autodiff: the reference for a
/// fused backward, and the measurement of what one would cost.
///
/// # Shapes
/// - `feats` `[N_in, C_in]`, `weight` `[K, C_in, C_out]`, `grad_out` `[N_out, C_out]`
/// - returns `([N_in, C_in], [K, C_in, C_out])`
pub fn sparse_conv_backward(
    feats: Tensor<2>,
    weight: Tensor<3>,
    grad_out: Tensor<2>,
    map: &DeviceMap,
) -> Result<(Tensor<2>, Tensor<3>), SparseError> {
    let [rows, cin] = feats.dims();
    let [kv, _, cout] = weight.dims();
    if grad_out.dims() != [map.num_outputs(), cout] {
        return Err(SparseError::Rows {
            op: "sparse conv backward",
            expected: map.num_outputs(),
            got: grad_out.dims()[0],
        });
    }
    if rows != map.num_inputs() || kv != map.kernel_volume() {
        return Err(SparseError::Rows {
            op: "sparse conv backward",
            expected: map.num_inputs(),
            got: rows,
        });
    }
    let options = (&feats.device(), feats.dtype());
    let wt = |k: usize| weight.clone().narrow(0, k, 1).reshape([cin, cout]).transpose();
    let mut gw: Vec<Option<Tensor<2>>> = vec![None; kv];
    let mut gx = match map.identity() {
        Some(k) => {
            gw[k] = Some(feats.clone().transpose().matmul(grad_out.clone()));
            grad_out.clone().matmul(wt(k))
        }
        None => Tensor::zeros([rows, cin], options),
    };
    for p in map.offsets() {
        let gy = grad_out.clone().select(0, map.output_rows(p));
        let xk = feats.clone().select(0, map.input_rows(p));
        gw[p.k] = Some(xk.transpose().matmul(gy.clone()));
        gx = gx.select_assign(0, map.input_rows(p), gy.matmul(wt(p.k)), IndexingUpdateOp::Add);
    }
    let gw =
        gw.into_iter().map(|g| g.unwrap_or_else(|| Tensor::zeros([cin, cout], options))).collect();
    Ok((gx, Tensor::stack(gw, 0)))
}

/// Shape of a [`SparseConv`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SparseConvConfig {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Kernel offsets: 27 (3³), 125 (5³), 8 (2³, down or transposed), 1 (1×1×1).
    pub kernel_volume: usize,
    /// Add a learned per-channel bias (MinkUNet uses one only in its head).
    pub bias: bool,
}

impl SparseConvConfig {
    /// A convolution without bias.
    pub fn new(in_channels: usize, out_channels: usize, kernel_volume: usize) -> Self {
        SparseConvConfig { in_channels, out_channels, kernel_volume, bias: false }
    }

    /// The same with a bias.
    pub fn with_bias(self, bias: bool) -> Self {
        SparseConvConfig { bias, ..self }
    }

    /// A layer with Kaiming-normal (fan_out = K · C_out) weights drawn from `rng`; the bias, if
    /// any, starts at zero.
    pub fn init(&self, rng: &mut SplitMix64, device: &Device) -> Result<SparseConv, SparseError> {
        for (key, v) in [
            ("in_channels", self.in_channels),
            ("out_channels", self.out_channels),
            ("kernel_volume", self.kernel_volume),
        ] {
            if v == 0 {
                return Err(SparseError::Config { key, detail: "must be at least 1".into() });
            }
        }
        let shape = [self.kernel_volume, self.in_channels, self.out_channels];
        let weight =
            kaiming_normal_fan_out(rng, shape, self.kernel_volume * self.out_channels, device);
        let bias =
            self.bias.then(|| param(vec![0.0; self.out_channels], [self.out_channels], device));
        Ok(SparseConv { weight, bias })
    }
}

/// A sparse convolution layer.
#[derive(Module, Debug)]
pub struct SparseConv {
    /// Kernel `[K, C_in, C_out]`.
    pub weight: Param<Tensor<3>>,
    /// Per-channel bias `[C_out]`.
    pub bias: Option<Param<Tensor<1>>>,
}

impl SparseConv {
    /// `(K, C_in, C_out)`.
    pub fn dims(&self) -> [usize; 3] {
        self.weight.dims()
    }

    /// Convolves `x` over `map` onto the voxels `out_coords` at tensor stride `out_stride`.
    ///
    /// # Shapes
    /// - `x`: `[map.num_inputs(), C_in]`
    /// - output: `[out_coords.len() = map.num_outputs(), C_out]`
    pub fn forward(
        &self,
        x: &SparseTensor,
        map: &DeviceMap,
        out_coords: Arc<[Coord]>,
        out_stride: u32,
    ) -> Result<SparseTensor, SparseError> {
        if out_coords.len() != map.num_outputs() {
            return Err(SparseError::Rows {
                op: "sparse conv output",
                expected: map.num_outputs(),
                got: out_coords.len(),
            });
        }
        let y = sparse_conv(x.feats().clone(), self.weight.val(), map)?;
        SparseTensor::new(out_coords, self.add_bias(y), out_stride)
    }

    /// A submanifold convolution: output on `x`'s own voxels and stride.
    pub fn forward_subm(
        &self,
        x: &SparseTensor,
        map: &DeviceMap,
    ) -> Result<SparseTensor, SparseError> {
        if map.num_outputs() != x.len() {
            return Err(SparseError::Rows {
                op: "submanifold conv",
                expected: map.num_outputs(),
                got: x.len(),
            });
        }
        let y = sparse_conv(x.feats().clone(), self.weight.val(), map)?;
        Ok(x.with_feats(self.add_bias(y)))
    }

    /// A 1×1×1 convolution (a per-voxel linear map): needs `K = 1`.
    pub fn forward_pointwise(&self, x: &SparseTensor) -> Result<SparseTensor, SparseError> {
        let [kv, cin, cout] = self.dims();
        if kv != 1 {
            return Err(SparseError::KernelVolume { op: "pointwise conv", expected: kv, got: 1 });
        }
        if x.channels() != cin {
            return Err(SparseError::Channels {
                op: "pointwise conv",
                expected: cin,
                got: x.channels(),
            });
        }
        let y = x.feats().clone().matmul(self.weight.val().reshape([cin, cout]));
        Ok(x.with_feats(self.add_bias(y)))
    }

    fn add_bias(&self, y: Tensor<2>) -> Tensor<2> {
        match &self.bias {
            Some(b) => y.add(b.val().unsqueeze_dim(0)),
            None => y,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sparse::testing::{
        Grid, assert_close, dense_conv, dense_down, dense_up, random_coords, random_values,
        tensor64, values,
    };
    use burn::tensor::Device;
    use lidar::kernel_map::{KernelMap, downsample, submanifold};

    const CIN: usize = 3;
    const COUT: usize = 4;

    /// A dense reference: `(feats, weight) -> outputs at the output coordinates`.
    type Reference = Box<dyn Fn(&[f64], &[f64]) -> Vec<f64>>;

    /// One convolution case: the map, its two coordinate sets, and a dense reference
    /// `f(feats, weight) -> outputs at the output coordinates`.
    struct Case {
        name: &'static str,
        map: KernelMap,
        n_in: usize,
        n_out: usize,
        reference: Reference,
    }

    /// Submanifold 3³ and 5³, stride-2 down and transposed up over a random two-item grid
    /// `[lo, hi)³` (even bounds; negative coordinates included) with a fraction `p` of the sites
    /// active.
    fn cases(seed: u64, lo: i32, hi: i32, p: f64) -> Vec<Case> {
        let mut rng = SplitMix64::new(seed);
        let fine = random_coords(&mut rng, 2, lo, hi, p);
        let mut out = Vec::new();
        for (name, kernel) in [("submanifold 3³", 3), ("submanifold 5³", 5)] {
            let coords = fine.clone();
            out.push(Case {
                name,
                map: submanifold(&fine, kernel).expect("valid coords"),
                n_in: fine.len(),
                n_out: fine.len(),
                reference: Box::new(move |x, w| {
                    let g = Grid::scatter(2, lo, hi, &coords, x, CIN);
                    dense_conv(&g, w, kernel, COUT).gather(&coords)
                }),
            });
        }
        let d = downsample(&fine).expect("valid coords");
        let (fine2, coarse) = (fine.clone(), d.coords.clone());
        out.push(Case {
            name: "stride-2 down",
            map: d.map.clone(),
            n_in: fine.len(),
            n_out: coarse.len(),
            reference: Box::new(move |x, w| {
                let g = Grid::scatter(2, lo, hi, &fine2, x, CIN);
                let ones = Grid::scatter(2, lo, hi, &fine2, &vec![1.0; fine2.len()], 1);
                let (dense, occupied) = dense_down(&g, &ones, w, COUT);
                assert_eq!(occupied, coarse, "coarse set differs from the dense one");
                dense.gather(&coarse)
            }),
        });
        let (fine3, coarse3) = (fine.clone(), d.coords.clone());
        out.push(Case {
            name: "transposed up",
            map: d.map.transpose(),
            n_in: d.coords.len(),
            n_out: fine.len(),
            reference: Box::new(move |x, w| {
                let g = Grid::scatter(2, lo / 2, hi / 2, &coarse3, x, CIN);
                dense_up(&g, w, COUT).gather(&fine3)
            }),
        });
        out
    }

    fn kernel_volume(c: &Case) -> usize {
        c.map.kernel_volume()
    }

    /// Both implementations of the convolution.
    type ConvFn = fn(Tensor<2>, Tensor<3>, &DeviceMap) -> Result<Tensor<2>, SparseError>;
    const IMPLS: [(&str, ConvFn); 2] = [("fused", sparse_conv), ("composed", sparse_conv_composed)];

    #[test]
    fn forward_matches_dense_nested_loop_convolution() {
        for device in [Device::flex(), Device::flex().autodiff()] {
            for seed in [1, 2, 3] {
                for case in cases(seed, -4, 4, 0.3) {
                    let mut rng = SplitMix64::new(seed + 100);
                    let kv = kernel_volume(&case);
                    let x = random_values(&mut rng, case.n_in * CIN);
                    let w = random_values(&mut rng, kv * CIN * COUT);
                    let want = (case.reference)(&x, &w);
                    assert!(want.iter().any(|v| *v != 0.0), "{}: trivial case", case.name);
                    let map = DeviceMap::new(&case.map, &device);
                    for (name, conv) in IMPLS {
                        let got = conv(
                            tensor64(x.clone(), [case.n_in, CIN], &device),
                            tensor64(w.clone(), [kv, CIN, COUT], &device),
                            &map,
                        )
                        .expect("shapes fit");
                        assert_eq!(got.dims(), [case.n_out, COUT], "{}", case.name);
                        assert_close(&values(got), &want, 1e-12, &format!("{name} {}", case.name));
                    }
                }
            }
        }
    }

    #[test]
    fn gradients_match_central_differences_of_the_reference() {
        let device = Device::flex().autodiff();
        // A 4³ box keeps the finite differences (two reference passes per entry) fast.
        for (case, (impl_name, conv)) in
            cases(7, -2, 2, 0.4).iter().flat_map(|c| IMPLS.map(|i| (c, i)))
        {
            let mut rng = SplitMix64::new(8);
            let kv = kernel_volume(case);
            let x = random_values(&mut rng, case.n_in * CIN);
            let w = random_values(&mut rng, kv * CIN * COUT);
            // L = Σ r ⊙ conv(x, W) with a random r, so dL/dout = r.
            let r = random_values(&mut rng, case.n_out * COUT);
            let loss_of = |x: &[f64], w: &[f64]| -> f64 {
                (case.reference)(x, w).iter().zip(&r).map(|(a, b)| a * b).sum()
            };
            let xt = tensor64(x.clone(), [case.n_in, CIN], &device).require_grad();
            let wt = tensor64(w.clone(), [kv, CIN, COUT], &device).require_grad();
            let map = DeviceMap::new(&case.map, &device);
            let out = conv(xt.clone(), wt.clone(), &map).expect("shapes fit");
            let loss = out.mul(tensor64(r.clone(), [case.n_out, COUT], &device)).sum();
            let grads = loss.backward();
            let gx = values(xt.grad(&grads).expect("x gradient"));
            let gw = values(wt.grad(&grads).expect("W gradient"));

            // Central differences in f64; the loss is bilinear, so the only error is rounding.
            // Per entry for a random sample of entries, and along random directions (which
            // weigh every entry at once): (L(v + h·u) − L(v − h·u)) / 2h = ⟨∇L, u⟩.
            let h = 1e-3;
            let fd = |v: &[f64], u: &[f64], f: &dyn Fn(&[f64]) -> f64| {
                let a: Vec<f64> = v.iter().zip(u).map(|(a, b)| a + h * b).collect();
                let b: Vec<f64> = v.iter().zip(u).map(|(a, b)| a - h * b).collect();
                (f(&a) - f(&b)) / (2.0 * h)
            };
            let lx = |v: &[f64]| loss_of(v, &w);
            let lw = |v: &[f64]| loss_of(&x, v);
            for (name, v, g, f) in
                [("x", &x, &gx, &lx as &dyn Fn(&[f64]) -> f64), ("W", &w, &gw, &lw)]
            {
                for _ in 0..24 {
                    let i = rng.below(v.len() as u64) as usize;
                    let mut e = vec![0.0; v.len()];
                    e[i] = 1.0;
                    let want = fd(v, &e, f);
                    assert_close(
                        &[g[i]],
                        &[want],
                        1e-8,
                        &format!("{impl_name} {}: dL/d{name}[{i}]", case.name),
                    );
                }
                for _ in 0..3 {
                    let u = random_values(&mut rng, v.len());
                    let want = fd(v, &u, f);
                    let got: f64 = g.iter().zip(&u).map(|(a, b)| a * b).sum();
                    assert_close(
                        &[got],
                        &[want],
                        1e-8,
                        &format!("{impl_name} {}: ⟨dL/d{name}, u⟩", case.name),
                    );
                }
            }
            assert!(gw.iter().any(|v| *v != 0.0), "{}: zero weight gradient", case.name);
        }
    }

    #[test]
    fn hand_backward_equals_autodiff_of_both_implementations() {
        let device = Device::flex().autodiff();
        let plain = Device::flex();
        for case in cases(9, -4, 4, 0.3) {
            let mut rng = SplitMix64::new(10);
            let kv = kernel_volume(&case);
            let x = random_values(&mut rng, case.n_in * CIN);
            let w = random_values(&mut rng, kv * CIN * COUT);
            let r = random_values(&mut rng, case.n_out * COUT);
            let (gx, gw) = sparse_conv_backward(
                tensor64(x.clone(), [case.n_in, CIN], &plain),
                tensor64(w.clone(), [kv, CIN, COUT], &plain),
                tensor64(r.clone(), [case.n_out, COUT], &plain),
                &DeviceMap::new(&case.map, &plain),
            )
            .expect("shapes fit");
            let (gx, gw) = (values(gx), values(gw));
            for (name, conv) in IMPLS {
                let xt = tensor64(x.clone(), [case.n_in, CIN], &device).require_grad();
                let wt = tensor64(w.clone(), [kv, CIN, COUT], &device).require_grad();
                let out = conv(xt.clone(), wt.clone(), &DeviceMap::new(&case.map, &device))
                    .expect("shapes fit");
                let loss = out.mul(tensor64(r.clone(), [case.n_out, COUT], &device)).sum();
                let grads = loss.backward();
                let auto_x = values(xt.grad(&grads).expect("x gradient"));
                let auto_w = values(wt.grad(&grads).expect("W gradient"));
                assert_close(&gx, &auto_x, 1e-12, &format!("{name} {}: dL/dx", case.name));
                assert_close(&gw, &auto_w, 1e-12, &format!("{name} {}: dL/dW", case.name));
            }
        }
    }

    /// Only the input or only the weight tracked: the fused backward skips the other.
    #[test]
    fn fused_backward_with_one_tracked_input() {
        assert!(runs_fused(&Device::flex()) && runs_fused(&Device::flex().autodiff()));
        let device = Device::flex().autodiff();
        let case = &cases(4, -4, 4, 0.3)[0];
        let mut rng = SplitMix64::new(11);
        let x = random_values(&mut rng, case.n_in * CIN);
        let w = random_values(&mut rng, 27 * CIN * COUT);
        let map = DeviceMap::new(&case.map, &device);
        for track_x in [true, false] {
            let xt = tensor64(x.clone(), [case.n_in, CIN], &device);
            let wt = tensor64(w.clone(), [27, CIN, COUT], &device);
            let (xt, wt) = if track_x { (xt.require_grad(), wt) } else { (xt, wt.require_grad()) };
            let grads = sparse_conv(xt.clone(), wt.clone(), &map).expect("fits").sum().backward();
            assert_eq!(xt.grad(&grads).is_some(), track_x);
            assert_eq!(wt.grad(&grads).is_some(), !track_x);
        }
    }

    #[test]
    fn layer_forms_check_shapes_and_add_the_bias() {
        let device = Device::flex();
        let coords: Arc<[Coord]> = Arc::from(vec![[0, 0, 0, 0], [0, 0, 0, 1]].as_slice());
        let x = SparseTensor::new(
            coords.clone(),
            Tensor::from_data([[1.0f32, 2.0], [3.0, -1.0]], &device),
            1,
        )
        .expect("rows fit");
        // A 1×1×1 conv with W = [[1, 0, 2], [0, 1, -1]] and bias (0.5, 0, 0): rows
        // (1, 2) → (1.5, 2, 0) and (3, −1) → (3.5, −1, 7).
        let mut conv = SparseConvConfig::new(2, 3, 1)
            .with_bias(true)
            .init(&mut SplitMix64::new(0), &device)
            .expect("valid");
        conv.weight = param(vec![1.0, 0.0, 2.0, 0.0, 1.0, -1.0], [1, 2, 3], &device);
        conv.bias = Some(param(vec![0.5, 0.0, 0.0], [3], &device));
        let y = conv.forward_pointwise(&x).expect("shapes fit");
        assert_eq!(values(y.into_feats()), vec![1.5, 2.0, 0.0, 3.5, -1.0, 7.0]);

        let map = DeviceMap::new(&submanifold(&coords, 3).expect("valid"), &device);
        let wrong =
            SparseConvConfig::new(3, 2, 27).init(&mut SplitMix64::new(0), &device).expect("valid");
        let e = wrong.forward_subm(&x, &map).expect_err("channels");
        assert!(e.to_string().contains("2 input channels, the layer expects 3"), "{e}");
        let e = conv.forward_subm(&x, &map).expect_err("kernel volume");
        assert!(e.to_string().contains("27 offsets"), "{e}");
        let e = SparseConvConfig::new(2, 0, 27)
            .init(&mut SplitMix64::new(0), &device)
            .expect_err("zero channels");
        assert!(e.to_string().contains("out_channels"), "{e}");
        let short: Arc<[Coord]> = Arc::from(vec![[0, 0, 0, 0]].as_slice());
        let e = conv.forward(&x, &map, short, 1).expect_err("output rows");
        assert!(e.to_string().contains("1 feature rows for 2 voxels"), "{e}");
    }

    #[test]
    fn kaiming_init_has_fan_out_variance_and_repeats() {
        let device = Device::flex();
        let cfg = SparseConvConfig::new(16, 32, 27);
        let a = cfg.init(&mut SplitMix64::new(5), &device).expect("valid");
        let b = cfg.init(&mut SplitMix64::new(5), &device).expect("valid");
        let va = values(a.weight.val());
        assert_eq!(va, values(b.weight.val()));
        let n = va.len() as f64;
        let var = va.iter().map(|v| v * v).sum::<f64>() / n;
        let want = 2.0 / (27.0 * 32.0);
        // 13 824 draws: the sample variance is within a few percent of 2 / fan_out.
        assert!((var / want - 1.0).abs() < 0.05, "variance {var}, want {want}");
        assert!(a.bias.is_none());
    }
}
