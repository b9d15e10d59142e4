//! GPU/CPU parity: the sparse convolution, batch norm and a MinkUNet training step on the GPU
//! backend (burn's wgpu, where the sparse ops are composed from tensor operations) equal the
//! flex CPU backend (where they are the fused operations with their hand-written backward).
//!
//! Built only with a GPU feature. The device is `SWEEP_TEST_DEVICE` (default `vulkan:auto`: the
//! best adapter, which on a machine without a GPU is Mesa's lavapipe). CI runs these on lavapipe
//! (`.ci/run`), `bench/gpu_check.sh` on a real GPU; elsewhere, without a Vulkan adapter, they
//! print SKIPPED. Sizes are a few hundred voxels so that a
//! software Vulkan device runs each in seconds.

use burn::nn::loss::CrossEntropyLossConfig;
use burn::optim::momentum::MomentumConfig;
use burn::optim::{GradientsParams, SgdConfig};
use burn::tensor::{Device, Int, Tensor, TensorData};

use crate::device::ComputeDevice;
use crate::model::{Depth, MinkUNetConfig, NetMaps};
use crate::sparse::testing::random_coords;
use crate::sparse::{DeviceMap, SparseBatchNorm, runs_fused, sparse_conv};
use lidar::kernel_map::{Coord, KernelMap, downsample, submanifold};
use lidar::rng::SplitMix64;

/// Largest allowed `|gpu − cpu| / max(1, |cpu|)`. Both are f32; the GPU sums each output in
/// another order (its matmul tiles, the scatter-add's atomics), which moves the last bits of
/// every partial sum: about 1e-6 relative per op here, grown through a network's 30 layers,
/// its batch norms and one optimiser step to at most a few 1e-5 at these sizes.
const TOLERANCE: f32 = 2e-4;

/// The GPU under test (see the module docs), checked to be one; `None` (the test prints
/// SKIPPED) where the machine has no Vulkan adapter and `CI` is unset. In CI, which installs
/// lavapipe, a missing adapter fails the test.
fn gpu() -> Option<Device> {
    let spelled = std::env::var("SWEEP_TEST_DEVICE").unwrap_or_else(|_| "vulkan:auto".to_owned());
    let device = ComputeDevice::parse(&spelled).expect("SWEEP_TEST_DEVICE is a device");
    assert_ne!(device, ComputeDevice::Cpu, "SWEEP_TEST_DEVICE must name a GPU device");
    if let Err(why) = device.check_present() {
        assert!(std::env::var_os("CI").is_none(), "CI has no GPU to test: {why}");
        println!("SKIPPED: {why}");
        return None;
    }
    let device = device.burn().expect("a GPU build");
    assert!(!runs_fused(&device), "the GPU runs the composed sparse ops");
    println!("GPU under test: {spelled}: {:?}", device.identity().map(|i| i.name));
    Some(device)
}

fn floats<const D: usize>(values: &[f32], shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape), device)
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().expect("f32 data")
}

fn random(rng: &mut SplitMix64, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.range_f64(-1.0, 1.0) as f32).collect()
}

/// Asserts parity: the largest relative difference is within [`TOLERANCE`].
fn assert_parity(what: &str, gpu: &[f32], cpu: &[f32]) {
    assert_eq!(gpu.len(), cpu.len(), "{what}: lengths differ");
    assert!(cpu.iter().any(|v| *v != 0.0), "{what}: the CPU result is all zero: a trivial case");
    let (mut worst, mut at) = (0.0f32, 0);
    for (i, (g, c)) in gpu.iter().zip(cpu).enumerate() {
        let d = (g - c).abs() / c.abs().max(1.0);
        if d > worst || d.is_nan() {
            (worst, at) = (d, i);
        }
    }
    assert!(
        worst <= TOLERANCE,
        "{what}: entry {at}: GPU {} vs CPU {} (relative {worst:e} > {TOLERANCE:e})",
        gpu[at],
        cpu[at]
    );
    // Shown with --nocapture: how close, not only that it is within the tolerance.
    println!("{what}: largest relative difference {worst:.1e}");
}

/// A two-item cloud of about 190 voxels in `[-7, 7)³` (2 · 14³ sites, 3.5 % active).
fn cloud(seed: u64) -> Vec<Coord> {
    random_coords(&mut SplitMix64::new(seed), 2, -7, 7, 0.035)
}

/// Output, input gradient and weight gradient of `sparse_conv` with loss `Σ r ⊙ y`.
fn conv_pass(
    map: &KernelMap,
    x: &[f32],
    w: &[f32],
    r: &[f32],
    (cin, cout): (usize, usize),
    device: &Device,
) -> [Vec<f32>; 3] {
    let device = device.clone().autodiff();
    let dmap = DeviceMap::new(map, &device);
    let xt = floats(x, [map.num_inputs(), cin], &device).require_grad();
    let wt = floats(w, [map.kernel_volume(), cin, cout], &device).require_grad();
    let y = sparse_conv(xt.clone(), wt.clone(), &dmap).expect("shapes fit");
    let loss = y.clone().mul(floats(r, [map.num_outputs(), cout], &device)).sum();
    let grads = loss.backward();
    let gx = xt.grad(&grads).expect("x gradient");
    let gw = wt.grad(&grads).expect("W gradient");
    [host(y), host(gx), host(gw)]
}

#[test]
fn sparse_convolution_and_its_gradients_equal_the_cpu_fused_op() {
    let Some(gpu) = gpu() else { return };
    let fine = cloud(1);
    let down = downsample(&fine).expect("valid coords");
    let maps = [
        ("submanifold 3³", submanifold(&fine, 3).expect("valid coords")),
        ("submanifold 5³", submanifold(&fine, 5).expect("valid coords")),
        ("stride-2 down", down.map.clone()),
        ("transposed up", down.map.transpose()),
    ];
    let (cin, cout) = (8, 16);
    for (name, map) in &maps {
        let mut rng = SplitMix64::new(2);
        let x = random(&mut rng, map.num_inputs() * cin);
        let w = random(&mut rng, map.kernel_volume() * cin * cout);
        let r = random(&mut rng, map.num_outputs() * cout);
        let cpu = conv_pass(map, &x, &w, &r, (cin, cout), &Device::flex());
        let on_gpu = conv_pass(map, &x, &w, &r, (cin, cout), &gpu);
        for (part, (g, c)) in ["output", "dL/dx", "dL/dW"].iter().zip(on_gpu.iter().zip(&cpu)) {
            assert_parity(&format!("{name}: {part}"), g, c);
        }
    }
}

#[test]
fn batch_norm_and_its_gradients_equal_the_cpu() {
    let Some(gpu) = gpu() else { return };
    let (n, c) = (300, 16);
    let mut rng = SplitMix64::new(3);
    // Channels with their own offsets and scales, as a layer's outputs have.
    let x: Vec<f32> = random(&mut rng, n * c)
        .iter()
        .enumerate()
        .map(|(i, v)| v * (1 + i % c) as f32 + 0.5)
        .collect();
    let r = random(&mut rng, n * c);
    let pass = |device: &Device| {
        let device = device.clone().autodiff();
        let bn = SparseBatchNorm::new(c, &device);
        let xt = floats(&x, [n, c], &device).require_grad();
        let y = bn.forward_feats(xt.clone());
        let loss = y.clone().mul(floats(&r, [n, c], &device)).sum();
        let grads = loss.backward();
        [
            host(y),
            host(xt.grad(&grads).expect("x gradient")),
            host(bn.gamma.val().grad(&grads).expect("γ gradient")),
            host(bn.beta.val().grad(&grads).expect("β gradient")),
        ]
    };
    let (cpu, on_gpu) = (pass(&Device::flex()), pass(&gpu));
    for (part, (g, c)) in ["output", "dL/dx", "dL/dγ", "dL/dβ"].iter().zip(on_gpu.iter().zip(&cpu))
    {
        assert_parity(&format!("batch norm: {part}"), g, c);
    }
}

/// One SGD step (momentum 0.9, as training uses) of a width-0.25 MinkUNet14 on one ~190-voxel
/// batch: the loss, the logits before, and the logits after the step equal the CPU's. The step
/// moves the logits far more than the tolerance, so wrong gradients on either side would show.
#[test]
fn a_minkunet_training_step_equals_the_cpu() {
    let Some(gpu) = gpu() else { return };
    let coords = cloud(4);
    let n = coords.len();
    let labels: Vec<i64> = coords
        .iter()
        .map(|c| i64::from(((c[1] + c[2]).rem_euclid(2)) * 2 + i32::from(c[3] >= 0)))
        .collect();
    let step = |device: &Device| {
        let device = device.clone().autodiff();
        let maps = NetMaps::build(&coords, &device).expect("valid coords");
        let mut net = MinkUNetConfig::new(Depth::MinkUNet14)
            .with_width(0.25)
            .with_seed(5)
            .init(&device)
            .expect("valid config");
        let targets = Tensor::<1, Int>::from_data(TensorData::new(labels.clone(), [n]), &device);
        let ce = CrossEntropyLossConfig::new().init(&device);
        let forward = |net: &crate::model::MinkUNet| {
            let input = maps.input(Tensor::ones([n, 1], &device)).expect("rows fit");
            net.forward(input, &maps).expect("forward").logits.into_feats()
        };
        let before = forward(&net);
        let loss = ce.forward(before.clone(), targets);
        let loss_value = host(loss.clone());
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        let mut optim = SgdConfig::new()
            .with_momentum(Some(MomentumConfig { momentum: 0.9, dampening: 0.0, nesterov: false }))
            .init();
        net = optim.step(0.1, net, grads);
        [loss_value, host(before), host(forward(&net))]
    };
    let (cpu, on_gpu) = (step(&Device::flex()), step(&gpu));
    for (part, (g, c)) in
        ["loss", "logits before the step", "logits after"].iter().zip(on_gpu.iter().zip(&cpu))
    {
        assert_parity(&format!("MinkUNet14 step: {part}"), g, c);
    }
    let moved = cpu[1].iter().zip(&cpu[2]).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(moved > 100.0 * TOLERANCE, "the step moved the logits by only {moved}");
}

/// `--gpus all` counts the discrete GPUs the backend lists, and nothing else: `SWEEP_TEST_GPUS`
/// says how many the machine has (0 on lavapipe, a CPU-type adapter, which `vulkan:auto` still
/// takes).
#[test]
fn gpus_all_gives_one_device_per_discrete_gpu() {
    let Ok(want) = std::env::var("SWEEP_TEST_GPUS") else {
        assert!(std::env::var_os("CI").is_none(), "CI sets SWEEP_TEST_GPUS");
        println!("SKIPPED: SWEEP_TEST_GPUS (how many discrete GPUs this machine has) is unset");
        return;
    };
    let want: usize = want.parse().expect("SWEEP_TEST_GPUS is a count");
    match ComputeDevice::all_gpus() {
        Ok(all) => {
            assert_eq!(all.len(), want, "{all:?}");
            assert_eq!(all.first(), Some(&ComputeDevice::Gpu(0)));
        }
        Err(e) => {
            assert_eq!(want, 0, "{e}");
            assert!(e.contains("no discrete GPU found"), "{e}");
        }
    }
}

/// The loss terms of each step of a tiny run of `s` on `device`, in report order.
fn run_terms(s: &protocol::run::RunSpec, device: &Device) -> Vec<Vec<(String, f64)>> {
    let plan = crate::train::TrainPlan::new(s).expect("plan");
    let source = std::sync::Arc::new(
        lidar::source::Source::open(
            &s.source,
            lidar::source::Purpose::Train,
            s.data.train_scans,
            None,
        )
        .expect("synthetic source"),
    );
    let mut steps = Vec::new();
    let cancel = std::sync::atomic::AtomicBool::new(false);
    crate::train::train(&plan, source, None, device, None, &cancel, &mut |e| {
        if let crate::train::TrainEvent::Step(r) = e {
            steps.push(r.terms.clone());
        }
    })
    .unwrap_or_else(|e| panic!("{:?} trains on {device:?}: {e}", s.method));
    steps
}

/// Every recipe's loss terms at its first step (the same weights on both sides: every term's
/// forward on the GPU) and its second (after one optimiser step: every term's gradient), on a
/// synthetic scan at 2 m voxels so that lavapipe runs it in seconds. (NPN's, DISC's and L_FC's
/// confidence thresholds are discrete choices that logits a few 1e-5 apart could split; on
/// lavapipe none does: the largest difference is 1.5e-5, DISC's hard term at step 2.)
#[test]
fn every_recipe_trains_on_the_gpu_as_on_the_cpu() {
    use crate::train::recipe_tests::{components, spec};
    use protocol::run::{Branch, Method};
    let Some(gpu) = gpu() else { return };
    for (m, c) in [
        (Method::Dglss, components(false, false, Branch::None)),
        (Method::Npn, components(false, true, Branch::None)),
        (Method::Tcl, components(true, false, Branch::None)),
        (Method::Disc, components(false, false, Branch::None)),
        (Method::Dune, components(true, true, Branch::Strong)),
    ] {
        let mut s = protocol::run::RunSpec { components: c, ..spec(m, 2) };
        s.model.voxel_size = 2.0;
        let (cpu, on_gpu) = (run_terms(&s, &Device::flex()), run_terms(&s, &gpu));
        assert_eq!(cpu.len(), 2, "{m:?}: two steps");
        for (step, (c, g)) in cpu.iter().zip(&on_gpu).enumerate() {
            let names = |t: &[(String, f64)]| t.iter().map(|x| x.0.clone()).collect::<Vec<_>>();
            assert_eq!(names(c), names(g), "{m:?} step {}: the same terms", step + 1);
            for ((name, cv), (_, gv)) in c.iter().zip(g) {
                let d = ((gv - cv).abs() / cv.abs().max(1.0)) as f32;
                println!(
                    "{m:?} step {}: {name}: CPU {cv:.6}, GPU {gv:.6}, relative {d:.1e}",
                    step + 1
                );
                assert!(d <= TOLERANCE, "{m:?} step {}: {name}: GPU {gv} vs CPU {cv}", step + 1);
            }
        }
    }
}
