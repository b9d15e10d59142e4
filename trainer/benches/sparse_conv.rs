//! One submanifold 3³ sparse convolution at 20 000 voxels of a synthetic KITTI-like scan, with
//! 32 and 64 channels in and out: forward on the plain flex device, and forward + backward on
//! the autodiff device (loss `Σ y ⊙ r` with a dense random `r`). Criterion's throughput is set
//! to the layer's FLOPs (`2 · pairs · C_in · C_out` for the forward, three times that for
//! forward + backward: dX and dW each cost one forward), so its `elem/s` column reads as FLOP/s. A dense `[20 000, C] · [C, C]` product
//! through the same backend gives the GEMM rate of this shape for comparison.
//!
//! Each is run for the fused operation with its own backward (`sparse_conv`, what the model
//! uses on flex) and for the composition of burn tensor operations differentiated by burn
//! (`sparse_conv_composed`), the measurement that decided for the fused one.
//!
//! A second group times MinkUNet34 (width 1) on the same voxels: an eval forward and a training
//! forward + backward.
//!
//! Run: `cargo bench -p trainer --bench sparse_conv`.

use std::hint::black_box;

use burn::module::Module;

use burn::tensor::{Device, Tensor, TensorData};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use lidar::Dataset;
use lidar::kernel_map::{Coord, submanifold};
use lidar::rng::SplitMix64;
use lidar::synth::{Domain, generate};
use lidar::voxel::{VoxelConfig, voxelize};
use trainer::model::{Depth, MinkUNetConfig, NetMaps};
use trainer::sparse::{DeviceMap, SparseError, sparse_conv, sparse_conv_composed};

/// Voxels in the benchmarked layer.
const VOXELS: usize = 20_000;

/// The `VOXELS` voxels nearest the sensor of a synthetic KITTI scan at 0.2 m (a dense, realistic
/// mix of road, walls, cars and vegetation), sorted.
fn cloud() -> Vec<Coord> {
    let scan = generate(Domain::Kitti, "train", 0, 1).expect("synthetic scan").scan;
    let cfg = VoxelConfig::paper(Dataset::SemanticKitti);
    let v = voxelize(&scan.points, &scan.labels, &cfg).expect("voxelise");
    assert!(v.len() >= VOXELS, "scan has only {} voxels", v.len());
    let centre = cfg.voxel_of([0.0, 0.0, 0.0]);
    let d2 = |c: &[i32; 3]| (0..3).map(|a| i64::from(c[a] - centre[a]).pow(2)).sum::<i64>();
    let mut near = v.coords.clone();
    near.sort_by_key(d2);
    near.truncate(VOXELS);
    let mut out: Vec<Coord> = near.into_iter().map(|c| [0, c[0], c[1], c[2]]).collect();
    out.sort_unstable();
    out
}

fn random(rng: &mut SplitMix64, n: usize, scale: f64) -> Vec<f32> {
    (0..n).map(|_| rng.range_f64(-scale, scale) as f32).collect()
}

/// A convolution implementation.
type ConvFn = fn(Tensor<2>, Tensor<3>, &DeviceMap) -> Result<Tensor<2>, SparseError>;
/// The fused operation and the tensor-op composition.
const IMPLS: [(&str, ConvFn); 2] = [("fused", sparse_conv), ("composed", sparse_conv_composed)];

fn bench(c: &mut Criterion) {
    let coords = cloud();
    let km = submanifold(&coords, 3).expect("valid coords");
    let pairs = km.num_pairs();
    eprintln!(
        "sparse_conv: {} voxels, {pairs} pairs of 3³ ({:.2} per voxel)",
        coords.len(),
        pairs as f64 / coords.len() as f64
    );
    let plain = Device::flex();
    let grad = Device::flex().autodiff();
    let map_plain = DeviceMap::new(&km, &plain);
    let map_grad = DeviceMap::new(&km, &grad);
    let mut rng = SplitMix64::new(9);
    let mut g = c.benchmark_group("subm3_20k");
    g.sample_size(20);
    for ch in [32usize, 64] {
        let n = coords.len();
        let x = random(&mut rng, n * ch, 1.0);
        let w = random(&mut rng, 27 * ch * ch, 0.1);
        let flops = 2 * pairs as u64 * (ch * ch) as u64;
        let t = |v: &[f32], shape: Vec<usize>| TensorData::new(v.to_vec(), shape);

        let xp = Tensor::<2>::from_data(t(&x, vec![n, ch]), &plain);
        let wp = Tensor::<3>::from_data(t(&w, vec![27, ch, ch]), &plain);
        let xg = Tensor::<2>::from_data(t(&x, vec![n, ch]), &grad);
        let wg = Tensor::<3>::from_data(t(&w, vec![27, ch, ch]), &grad);
        // A dense upstream gradient, as a next layer gives (the gradient of a bare `sum` is a
        // broadcast view, which no real layer produces).
        let upstream =
            Tensor::<2>::from_data(t(&random(&mut rng, n * ch, 1.0), vec![n, ch]), &grad);
        for (name, conv) in IMPLS {
            g.throughput(Throughput::Elements(flops));
            g.bench_function(format!("{name}/forward/c{ch}"), |b| {
                b.iter(|| {
                    let y = conv(xp.clone(), wp.clone(), &map_plain).expect("shapes fit");
                    black_box(y.into_data());
                })
            });
            g.throughput(Throughput::Elements(3 * flops));
            g.bench_function(format!("{name}/forward_backward/c{ch}"), |b| {
                b.iter(|| {
                    let (x, w) = (xg.clone().require_grad(), wg.clone().require_grad());
                    let y = conv(x.clone(), w.clone(), &map_grad).expect("shapes fit");
                    let grads = y.mul(upstream.clone()).sum().backward();
                    black_box(x.grad(&grads).map(|t| t.into_data()));
                    black_box(w.grad(&grads).map(|t| t.into_data()));
                })
            });
        }

        // The same FLOPs as one dense GEMM of this width: [pairs, C] · [C, C].
        g.throughput(Throughput::Elements(flops));
        let a =
            Tensor::<2>::from_data(t(&random(&mut rng, pairs * ch, 1.0), vec![pairs, ch]), &plain);
        let b_ = wp.clone().narrow(0, 0, 1).reshape([ch, ch]);
        g.bench_function(format!("dense_gemm/c{ch}"), |b| {
            b.iter(|| black_box(a.clone().matmul(b_.clone()).into_data()))
        });
    }
    g.finish();

    // The whole network on the same cloud: one eval forward and one training step's forward +
    // backward of MinkUNet34 at width 1 (37.8 M parameters), for planning the training loop.
    let mut g = c.benchmark_group("minkunet34_20k");
    g.sample_size(10);
    for (name, device) in [("forward", &plain), ("forward_backward", &grad)] {
        let maps = NetMaps::build(&coords, device).expect("valid coords");
        let net = MinkUNetConfig::new(Depth::MinkUNet34).init(device).expect("valid config");
        let net = if device.is_autodiff() { net } else { net.valid() };
        g.bench_function(name, |b| {
            b.iter(|| {
                let input = maps.input(Tensor::ones([coords.len(), 1], device)).expect("rows");
                let logits = net.forward(input, &maps).expect("forward").logits.into_feats();
                if device.is_autodiff() {
                    black_box(logits.sum().backward());
                } else {
                    black_box(logits.into_data());
                }
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
