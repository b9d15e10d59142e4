//! Inference plus scoring throughput in raw points per second, on synthetic-KITTI validation
//! scans (about 120k points, 25k voxels each at 0.2 m): voxels, kernel maps, an evaluation
//! forward, argmax, point→voxel lookup and the confusion matrix, as `evaluator::infer` runs them
//! over a split.
//!
//! Cases: MinkUNet18 at width 0.5 (the benchmark's main network), MinkUNet14 at width 0.25 (the
//! small profile's), and scoring alone (confusion matrix of given predictions plus both rules'
//! scores). Flat sampling with 10 samples keeps the whole run under a minute on 2 cores.

use std::hint::black_box;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use burn::tensor::Device;
use criterion::{Criterion, SamplingMode, Throughput, criterion_group, criterion_main};
use evaluator::{Confusion, InferConfig, ScoringRule, infer};
use lidar::Scan;
use lidar::reader::DatasetReader;
use lidar::synth::{Domain, SynthSplit};
use lidar::voxel::VoxelConfig;
use trainer::model::{Depth, MinkUNetConfig};

fn scans(n: u32) -> Vec<Scan> {
    let split = SynthSplit::new(Domain::Kitti, "val", n, 0).expect("valid split");
    (0..n as usize).map(|i| split.read(i).expect("generates")).collect()
}

fn bench(c: &mut Criterion) {
    let scans = scans(2);
    let points: u64 = scans.iter().map(|s| s.len() as u64).sum();
    let device = Device::flex();
    let cfg = InferConfig::new(lidar::Dataset::SemanticKitti, VoxelConfig::PAPER_VOXEL_SIZE, 2)
        .expect("valid");
    let stop = AtomicBool::new(false);

    let mut g = c.benchmark_group("infer");
    g.sample_size(10)
        .sampling_mode(SamplingMode::Flat)
        .warm_up_time(Duration::from_secs(1))
        .throughput(Throughput::Elements(points));
    for (name, depth, width) in
        [("minkunet18_w0.5", Depth::MinkUNet18, 0.5), ("minkunet14_w0.25", Depth::MinkUNet14, 0.25)]
    {
        let model = MinkUNetConfig::new(depth).with_width(width).init(&device).expect("valid");
        // Ten flat samples of one iteration each fit these windows on 2 cores.
        g.measurement_time(Duration::from_secs(if depth == Depth::MinkUNet18 { 15 } else { 5 }));
        g.bench_function(format!("{name}/2_kitti_scans"), |b| {
            b.iter(|| {
                let run = infer(&model, &cfg, scans.len(), |i| Ok(scans[i].clone()), |_| {}, &stop)
                    .expect("inference");
                black_box(run.confusion.score(ScoringRule::AllClasses).miou)
            })
        });
    }
    // Scoring alone: predictions from a fixed pattern over the same points.
    let preds: Vec<Vec<u8>> =
        scans.iter().map(|s| (0..s.len()).map(|i| (i * 7 % 10) as u8 + 1).collect()).collect();
    g.measurement_time(Duration::from_secs(2));
    g.bench_function("score_only/2_kitti_scans", |b| {
        b.iter(|| {
            let mut m = Confusion::new();
            for (s, p) in scans.iter().zip(&preds) {
                m.add(&s.labels, p).expect("valid");
            }
            black_box((m.score(ScoringRule::AllClasses).miou, m.score(ScoringRule::Poss).miou))
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
