//! The Rust side of `bench/sparse_compare.py`: times one submanifold 3³ sparse convolution and
//! one MinkUNet training step, writes the inputs the other implementations need to `bench/out/`
//! and the timings to a JSON file.
//!
//! Work timed (median of `--repeat` runs after one warm-up, on the clock below):
//! - **conv**: one 3³ submanifold layer on the 20 000 voxels nearest the sensor of synthetic-KITTI
//!   scan 0 at 0.2 m (the cloud of `benches/sparse_conv.rs`), 32→32 and 64→64 channels, forward
//!   on the plain flex device and forward + backward (loss `Σ y ⊙ r`, dense random `r`) on the
//!   autodiff device, for the fused operation and the tensor-op composition;
//! - **step**: one training step of MinkUNet — forward, cross-entropy over the labelled voxels,
//!   backward, SGD (momentum 0.9, weight decay 1e-4) — on the whole of that scan at 0.2 m, at the
//!   `small` (MinkUNet18, width 0.5) and `paper` (MinkUNet34, width 1.0) sizes. The kernel maps
//!   are built once outside the timed step, as the training loop's loader thread does; their
//!   build time is reported apart.
//!
//! Files written next to `--out` (raw little-endian arrays, row-major):
//! `subm20k.coords.i32` `[N, 4]` (batch, x, y, z); for C in 32, 64: `subm20k_cC.x.f32` `[N, C]`,
//! `subm20k_cC.w.f32` `[27, C, C]` (offsets in `cube_offsets` order: input = output + d),
//! `subm20k_cC.y.f32` `[N, C]` (the fused forward); `scan0.coords.i32` `[M, 4]` and
//! `scan0.labels.u8` `[M]` for the step.
//!
//! Threads: burn's flex backend runs on rayon's global pool, so the caller sets
//! `RAYON_NUM_THREADS`; the value is recorded in the JSON.
//!
//! Clock: wall time by default; `BENCH_CLOCK=cpu` times the CPU time of all the process's
//! threads instead (summed from `/proc/self/task/*/schedstat`, which moves in scheduler ticks:
//! a layer sample is then the mean of as many calls as last about 200 ms), for runs on a shared,
//! overloaded box. The clock used is recorded in the JSON.
//!
//! Device: the training steps run on `--device` (default `cpu`; a GPU with a GPU build, where the
//! sparse ops are the composed ones); the layer benchmark is always the CPU's.
//!
//! Run: `RAYON_NUM_THREADS=1 cargo run --release -p trainer --example bench_step -- --out
//! bench/out/step.rust.t1.json` (`--help` lists the options).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use burn::nn::loss::CrossEntropyLossConfig;
use burn::optim::decay::WeightDecayConfig;
use burn::optim::momentum::MomentumConfig;
use burn::optim::{GradientsParams, SgdConfig};
use burn::tensor::{Device, Int, Tensor, TensorData};
use lidar::kernel_map::{Coord, submanifold, unet_maps};
use lidar::rng::SplitMix64;
use lidar::synth::{Domain, generate};
use lidar::voxel::{VoxelConfig, voxelize};
use lidar::{Dataset, IGNORE, NUM_CLASSES};
use serde_json::{Value, json};
use trainer::device::ComputeDevice;
use trainer::model::maps::{STEM_KERNEL, UNET_DEPTH};
use trainer::model::{Depth, MinkUNet, MinkUNetConfig, NetMaps};
use trainer::sparse::{DeviceMap, SparseError, sparse_conv, sparse_conv_composed};

/// The allocator of `sweep` itself (`trainer::alloc`).
#[global_allocator]
static ALLOCATOR: trainer::alloc::Allocator = trainer::alloc::Allocator;

/// Waits for the work `device` has queued (a no-op on the CPU).
fn sync(device: &Device) -> Result<(), BenchError> {
    device.sync().map_err(|e| BenchError::Device(format!("waiting for the device: {e:?}")))
}

/// Seconds on the benchmark's clock (see the module docs): wall or process CPU time.
fn now(cpu: bool, origin: Instant) -> f64 {
    if !cpu {
        return origin.elapsed().as_secs_f64();
    }
    let ns: u64 = std::fs::read_dir("/proc/self/task")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|t| std::fs::read_to_string(t.path().join("schedstat")).ok())
        .filter_map(|s| s.split_whitespace().next().and_then(|v| v.parse::<u64>().ok()))
        .sum();
    ns as f64 * 1e-9
}

/// Whether `BENCH_CLOCK=cpu` asks for CPU time.
fn cpu_clock() -> bool {
    std::env::var("BENCH_CLOCK").is_ok_and(|v| v == "cpu")
}

/// Voxels in the benchmarked layer.
const VOXELS: usize = 20_000;
/// Channel counts of the layer benchmark.
const CHANNELS: [usize; 2] = [32, 64];
/// Learning rate of the timed SGD steps (any positive rate costs the same).
const LR: f64 = 0.01;

/// What can stop the benchmark.
#[derive(Debug, thiserror::Error)]
enum BenchError {
    /// A bad command line.
    #[error("arguments: {0} (see --help)")]
    Args(String),
    /// The step's device is not built in or failed.
    #[error("{0}")]
    Device(String),
    /// Writing an output file failed.
    #[error("writing {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Building or running the network failed.
    #[error("{0}")]
    Sparse(#[from] SparseError),
    /// Building the scan, voxels or kernel maps failed.
    #[error("{0}")]
    Data(#[from] lidar::DataError),
    /// A tensor did not convert back to f32 values.
    #[error("reading a {what} tensor back: {detail}")]
    Readback {
        /// Which tensor.
        what: &'static str,
        /// burn's message.
        detail: String,
    },
}

/// The command line.
struct Args {
    out: PathBuf,
    repeat: usize,
    step_repeat: usize,
    paper_repeat: usize,
    conv: bool,
    sizes: Vec<String>,
    device: ComputeDevice,
}

const USAGE: &str = "bench_step [--out FILE.json] [--repeat N] [--step-repeat N] \
[--paper-repeat N] [--sizes small,paper] [--no-conv] [--device D]\n\
  --out           result file; inputs go to its folder (default bench/out/step.rust.json)\n\
  --repeat        timed runs of each conv case (default 10)\n\
  --step-repeat   timed training steps at the small size (default 5)\n\
  --paper-repeat  timed training steps at the paper size (default 3)\n\
  --sizes         network sizes to time, comma separated (default small,paper; none: '')\n\
  --no-conv       skip the layer benchmark\n\
  --device        where the training steps run: cpu (default), vulkan:N, vulkan:auto (a GPU\n\
                  build: --features trainer/gpu); the layer benchmark is the CPU's\n\
Threads: set RAYON_NUM_THREADS.";

fn parse_args() -> Result<Option<Args>, BenchError> {
    let mut a = Args {
        out: PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../bench/out/step.rust.json"),
        repeat: 10,
        step_repeat: 5,
        paper_repeat: 3,
        conv: true,
        sizes: vec!["small".into(), "paper".into()],
        device: ComputeDevice::Cpu,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value =
            || it.next().ok_or_else(|| BenchError::Args(format!("{flag} needs a value")));
        let count = |v: String| {
            v.parse::<usize>()
                .ok()
                .filter(|n| *n > 0)
                .ok_or_else(|| BenchError::Args(format!("{flag} {v}: need a positive count")))
        };
        match flag.as_str() {
            "--out" => a.out = PathBuf::from(value()?),
            "--repeat" => a.repeat = count(value()?)?,
            "--step-repeat" => a.step_repeat = count(value()?)?,
            "--paper-repeat" => a.paper_repeat = count(value()?)?,
            "--sizes" => {
                a.sizes =
                    value()?.split(',').filter(|s| !s.is_empty()).map(str::to_string).collect();
                if let Some(bad) = a.sizes.iter().find(|s| !matches!(s.as_str(), "small" | "paper"))
                {
                    return Err(BenchError::Args(format!("--sizes: unknown size {bad:?}")));
                }
            }
            "--no-conv" => a.conv = false,
            "--device" => a.device = ComputeDevice::parse(&value()?).map_err(BenchError::Args)?,
            "-h" | "--help" => {
                println!("{USAGE}");
                return Ok(None);
            }
            other => return Err(BenchError::Args(format!("unknown argument {other:?}"))),
        }
    }
    Ok(Some(a))
}

fn main() -> ExitCode {
    trainer::alloc::keep_freed_memory();
    match parse_args().and_then(|a| a.map_or(Ok(()), |a| run(&a))) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("bench_step: {e}");
            ExitCode::FAILURE
        }
    }
}

/// The whole of synthetic-KITTI scan 0 at 0.2 m: sorted level-0 coordinates and voxel labels.
fn scan_voxels() -> Result<(Vec<Coord>, Vec<u8>), BenchError> {
    let scan = generate(Domain::Kitti, "train", 0, 1)?.scan;
    let cfg = VoxelConfig::paper(Dataset::SemanticKitti);
    let v = voxelize(&scan.points, &scan.labels, &cfg)?;
    // `voxelize` sorts by (x, y, z): with batch 0 in front the rows stay sorted.
    let coords = v.coords.iter().map(|c| [0, c[0], c[1], c[2]]).collect();
    Ok((coords, v.labels))
}

/// The [`VOXELS`] voxels of `coords` nearest the sensor (the layer benchmark's cloud), sorted.
fn nearest(coords: &[Coord]) -> Result<Vec<Coord>, BenchError> {
    if coords.len() < VOXELS {
        return Err(BenchError::Args(format!("the scan has only {} voxels", coords.len())));
    }
    let centre = VoxelConfig::paper(Dataset::SemanticKitti).voxel_of([0.0, 0.0, 0.0]);
    let d2 = |c: &Coord| (0..3).map(|a| i64::from(c[a + 1] - centre[a]).pow(2)).sum::<i64>();
    let mut near = coords.to_vec();
    // Stable, so ties keep the (x, y, z) order, as in `benches/sparse_conv.rs`.
    near.sort_by_key(d2);
    near.truncate(VOXELS);
    near.sort_unstable();
    Ok(near)
}

fn random(rng: &mut SplitMix64, n: usize, scale: f64) -> Vec<f32> {
    (0..n).map(|_| rng.range_f64(-scale, scale) as f32).collect()
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), BenchError> {
    std::fs::write(path, bytes).map_err(|source| BenchError::Io { path: path.into(), source })
}

fn write_f32(path: &Path, v: &[f32]) -> Result<(), BenchError> {
    write(path, &v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<_>>())
}

fn write_coords(path: &Path, coords: &[Coord]) -> Result<(), BenchError> {
    write(path, &coords.iter().flatten().flat_map(|x| x.to_le_bytes()).collect::<Vec<_>>())
}

fn to_vec(t: Tensor<2>, what: &'static str) -> Result<Vec<f32>, BenchError> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .map_err(|e| BenchError::Readback { what, detail: format!("{e:?}") })
}

/// Runs `f` once to warm up, then `repeat` times; returns the wall times in seconds.
fn time(
    repeat: usize,
    mut f: impl FnMut() -> Result<(), BenchError>,
) -> Result<Vec<f64>, BenchError> {
    let warm = Instant::now();
    f()?;
    let (cpu, origin) = (cpu_clock(), Instant::now());
    // The CPU clock moves in scheduler ticks (up to 4 ms stale), so on it one sample is the mean
    // of enough calls to last about 200 ms.
    let calls =
        if cpu { (0.2 / warm.elapsed().as_secs_f64().max(1e-6)).ceil() as usize } else { 1 };
    let mut out = Vec::with_capacity(repeat);
    for _ in 0..repeat {
        let t = now(cpu, origin);
        for _ in 0..calls {
            f()?;
        }
        out.push((now(cpu, origin) - t) / calls as f64);
    }
    Ok(out)
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    match s.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => s[n / 2],
        n => 0.5 * (s[n / 2 - 1] + s[n / 2]),
    }
}

fn timing(samples: &[f64]) -> Value {
    json!({ "median_s": median(samples), "samples_s": samples })
}

/// A convolution implementation.
type ConvFn = fn(Tensor<2>, Tensor<3>, &DeviceMap) -> Result<Tensor<2>, SparseError>;

/// The layer benchmark: writes the cloud and each width's inputs and fused output, times both
/// implementations.
fn conv_bench(coords: &[Coord], dir: &Path, repeat: usize) -> Result<Value, BenchError> {
    let km = submanifold(coords, 3)?;
    let pairs = km.num_pairs();
    let n = coords.len();
    eprintln!("conv: {n} voxels, {pairs} pairs of 3³ ({:.2} per voxel)", pairs as f64 / n as f64);
    write_coords(&dir.join("subm20k.coords.i32"), coords)?;
    let plain = Device::flex();
    let grad = Device::flex().autodiff();
    let map_plain = DeviceMap::new(&km, &plain);
    let map_grad = DeviceMap::new(&km, &grad);
    let mut rng = SplitMix64::new(9);
    let mut cases = serde_json::Map::new();
    for ch in CHANNELS {
        let x = random(&mut rng, n * ch, 1.0);
        let w = random(&mut rng, 27 * ch * ch, 0.1);
        let r = random(&mut rng, n * ch, 1.0);
        let t2 =
            |v: &[f32], d: &Device| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [n, ch]), d);
        let t3 = |v: &[f32], d: &Device| {
            Tensor::<3>::from_data(TensorData::new(v.to_vec(), [27, ch, ch]), d)
        };
        let (xp, wp) = (t2(&x, &plain), t3(&w, &plain));
        let (xg, wg, upstream) = (t2(&x, &grad), t3(&w, &grad), t2(&r, &grad));

        let fused = to_vec(sparse_conv(xp.clone(), wp.clone(), &map_plain)?, "fused output")?;
        let composed =
            to_vec(sparse_conv_composed(xp.clone(), wp.clone(), &map_plain)?, "composed output")?;
        let max_abs = fused.iter().fold(0f32, |m, v| m.max(v.abs()));
        let max_diff = fused.iter().zip(&composed).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
        let stem = format!("subm20k_c{ch}");
        write_f32(&dir.join(format!("{stem}.x.f32")), &x)?;
        write_f32(&dir.join(format!("{stem}.w.f32")), &w)?;
        write_f32(&dir.join(format!("{stem}.y.f32")), &fused)?;

        let mut case = serde_json::Map::new();
        case.insert("flops_forward".into(), json!(2 * pairs as u64 * (ch * ch) as u64));
        case.insert("max_abs_output".into(), json!(max_abs));
        case.insert("fused_vs_composed_max_abs_diff".into(), json!(max_diff));
        for (name, conv) in [("fused", sparse_conv as ConvFn), ("composed", sparse_conv_composed)] {
            let fwd = time(repeat, || {
                to_vec(conv(xp.clone(), wp.clone(), &map_plain)?, "forward").map(drop)
            })?;
            let fb = time(repeat, || {
                let (x, w) = (xg.clone().require_grad(), wg.clone().require_grad());
                let y = conv(x.clone(), w.clone(), &map_grad)?;
                let grads = y.mul(upstream.clone()).sum().backward();
                // Both gradients read back: the backward has really run.
                for g in [x.grad(&grads).map(|t| t.sum()), w.grad(&grads).map(|t| t.sum())] {
                    std::hint::black_box(g.map(|t| t.into_scalar::<f32>()));
                }
                Ok(())
            })?;
            eprintln!(
                "conv c{ch} {name}: forward {:.1} ms, forward+backward {:.1} ms",
                1e3 * median(&fwd),
                1e3 * median(&fb)
            );
            case.insert(format!("{name}_forward"), timing(&fwd));
            case.insert(format!("{name}_forward_backward"), timing(&fb));
        }
        cases.insert(format!("c{ch}"), Value::Object(case));
    }
    Ok(json!({ "voxels": n, "pairs": pairs, "cases": cases }))
}

/// Floating-point operations of one training step's GEMMs (a multiply-add is 2): each
/// convolution's forward `2·pairs·C_in·C_out` over its kernel map (1×1×1 convs and the head over
/// their voxels), the same again for `dL/dW`, and again for `dL/dx` except at the stem, whose
/// input needs no gradient. With the dense SGEMM peak this gives the step's GEMM time at peak.
fn step_gemm_flops(net: &MinkUNet, maps: &lidar::kernel_map::UNetMaps) -> f64 {
    let conv = |c: &trainer::sparse::SparseConv, pairs: usize| {
        let [_, cin, cout] = c.dims();
        2.0 * (pairs * cin * cout) as f64
    };
    let voxels = |level: usize| maps.coords[level].len();
    let stage = |s: &trainer::model::minkunet::Stage, level: usize| -> f64 {
        let pairs = maps.subm[level].num_pairs();
        s.blocks
            .iter()
            .map(|b| {
                let proj = b.proj.as_ref().map_or(0.0, |p| conv(&p.conv, voxels(level)));
                conv(&b.a.conv, pairs) + conv(&b.b.conv, pairs) + proj
            })
            .sum()
    };
    let depth = maps.down.len();
    let mut forward = conv(&net.head, voxels(0));
    for l in 0..depth {
        forward +=
            conv(&net.down[l].conv, maps.down[l].num_pairs()) + stage(&net.encoder[l], l + 1);
        let up = depth - 1 - l;
        forward += conv(&net.up[l].conv, maps.up[up].num_pairs()) + stage(&net.decoder[l], up);
    }
    let stem = conv(&net.stem.conv, maps.stem.num_pairs());
    3.0 * forward + 2.0 * stem
}

/// Runs one timed step; never inlined, so that a profile (`bench/step_profile.sh`) can count
/// the samples of the timed steps alone, without the set-up and the warm-up step.
#[inline(never)]
fn timed_step<A, R>(step: &mut impl FnMut(A) -> R, arg: A) -> R {
    step(arg)
}

/// One size's training steps: forward + loss, backward, SGD step, each timed.
fn step_bench(
    name: &str,
    cfg: &MinkUNetConfig,
    coords: &[Coord],
    labels: &[u8],
    repeat: usize,
    device: &Device,
) -> Result<Value, BenchError> {
    let device = device.clone().autodiff();
    let n = coords.len();
    let began = Instant::now();
    let host_maps = unet_maps(coords, UNET_DEPTH, STEM_KERNEL)?;
    let maps_s = began.elapsed().as_secs_f64();
    let maps = NetMaps::new(&host_maps, &device);
    let net = cfg.init(&device)?;
    let params = burn::module::Module::num_params(&net);
    let gemm_flops = step_gemm_flops(&net, &host_maps);
    // Cross-entropy over the labelled voxels (label c → column c − 1), as PyTorch's
    // `ignore_index` does.
    let (rows, cols): (Vec<i32>, Vec<i64>) = labels
        .iter()
        .enumerate()
        .filter(|&(_, &l)| l != IGNORE && usize::from(l) <= NUM_CLASSES)
        .map(|(i, &l)| (i as i32, i64::from(l) - 1))
        .unzip();
    let labelled = rows.len();
    let rows = Tensor::<1, Int>::from_data(TensorData::new(rows, [labelled]), &device);
    let targets = Tensor::<1, Int>::from_data(TensorData::new(cols, [labelled]), &device);
    let ce = CrossEntropyLossConfig::new().init(&device);
    let mut optim = SgdConfig::new()
        .with_momentum(Some(MomentumConfig { momentum: 0.9, dampening: 0.0, nesterov: false }))
        .with_weight_decay(Some(WeightDecayConfig::new(1e-4)))
        .init();
    let (mut fwd, mut bwd, mut opt, mut total) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (cpu, origin) = (cpu_clock(), Instant::now());
    let mut step = |net: MinkUNet| -> Result<_, BenchError> {
        let t0 = now(cpu, origin);
        let input = maps.input(Tensor::ones([n, 1], &device))?;
        let logits = net.forward(input, &maps)?.logits.into_feats();
        let loss = ce.forward(logits.select(0, rows.clone()), targets.clone());
        let value = loss.clone().into_scalar::<f32>();
        let t1 = now(cpu, origin);
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        // A GPU queues work: each part is timed to the end of what it queued.
        sync(&device)?;
        let t2 = now(cpu, origin);
        let net = optim.step(LR, net, grads);
        sync(&device)?;
        let t3 = now(cpu, origin);
        Ok((net, [t1 - t0, t2 - t1, t3 - t2, t3 - t0], value))
    };
    // Step 0 is the warm-up.
    let (mut net, _, value) = step(net)?;
    let mut losses = vec![value];
    for _ in 0..repeat {
        let (next, [f, b, o, t], value) = timed_step(&mut step, net)?;
        net = next;
        losses.push(value);
        fwd.push(f);
        bwd.push(b);
        opt.push(o);
        total.push(t);
    }
    eprintln!(
        "step {name} ({:?}, width {}): {:.3} s (forward {:.3}, backward {:.3}, sgd {:.3}); \
         GEMMs {:.2} GFLOP a step; losses {losses:?}",
        cfg.depth,
        cfg.width,
        median(&total),
        median(&fwd),
        median(&bwd),
        median(&opt),
        gemm_flops * 1e-9
    );
    Ok(json!({
        "depth": format!("{:?}", cfg.depth),
        "width": cfg.width,
        "voxels": n,
        "labelled_voxels": labelled,
        "level_voxels": host_maps.coords.iter().map(Vec::len).collect::<Vec<_>>(),
        "params_and_bn_stats": params,
        "maps_build_s": maps_s,
        "gemm_flops": gemm_flops,
        "repeat": repeat,
        "step": timing(&total),
        "forward_loss": timing(&fwd),
        "backward": timing(&bwd),
        "sgd": timing(&opt),
        "losses": losses,
    }))
}

fn run(a: &Args) -> Result<(), BenchError> {
    let dir = a.out.parent().map_or_else(|| PathBuf::from("."), Path::to_path_buf);
    std::fs::create_dir_all(&dir).map_err(|source| BenchError::Io { path: dir.clone(), source })?;
    let threads = std::env::var("RAYON_NUM_THREADS").ok().and_then(|v| v.parse::<usize>().ok());
    let threads = threads
        .filter(|t| *t > 0)
        .or_else(|| std::thread::available_parallelism().ok().map(usize::from));
    eprintln!("bench_step: threads {threads:?}");
    let device = a.device.burn().map_err(BenchError::Device)?;
    let (scan, labels) = scan_voxels()?;
    write_coords(&dir.join("scan0.coords.i32"), &scan)?;
    write(&dir.join("scan0.labels.u8"), &labels)?;
    let conv = if a.conv { conv_bench(&nearest(&scan)?, &dir, a.repeat)? } else { Value::Null };
    let mut steps = serde_json::Map::new();
    for size in &a.sizes {
        let (cfg, repeat) = match size.as_str() {
            "small" => (MinkUNetConfig::new(Depth::MinkUNet18).with_width(0.5), a.step_repeat),
            _ => (MinkUNetConfig::new(Depth::MinkUNet34), a.paper_repeat),
        };
        steps.insert(size.clone(), step_bench(size, &cfg, &scan, &labels, repeat, &device)?);
    }
    let out = json!({
        "threads": threads,
        "rayon_num_threads_env": std::env::var("RAYON_NUM_THREADS").ok(),
        "clock": if cpu_clock() { "cpu" } else { "wall" },
        "step_device": a.device.to_string(),
        "conv": conv,
        "step": steps,
    });
    let text = serde_json::to_string_pretty(&out)
        .map_err(|e| BenchError::Io { path: a.out.clone(), source: std::io::Error::other(e) })?;
    write(&a.out, text.as_bytes())?;
    eprintln!("bench_step: wrote {}", a.out.display());
    Ok(())
}
