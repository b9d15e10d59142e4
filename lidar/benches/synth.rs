//! Synthetic scan generation speed, per domain: scene building plus ray casting of one full scan on
//! one core (reported as scans/s through criterion's element throughput).
//!
//! Run with `cargo bench -p trainer --bench synth`.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use lidar::synth::{Domain, generate};

fn bench_generate(c: &mut Criterion) {
    let mut group = c.benchmark_group("synth_scan");
    group.throughput(Throughput::Elements(1));
    for domain in Domain::ALL {
        let split = domain.splits()[1];
        let mut index = 0u32;
        group.bench_function(domain.name(), |b| {
            b.iter(|| {
                // A new scene every iteration: the cost of the generator, not of one lucky scene.
                index = index.wrapping_add(1) % 64;
                black_box(generate(domain, split, index, 0).map(|s| s.scan.len()))
            });
        });
    }
    group.finish();
}

criterion_group!(benches, bench_generate);
criterion_main!(benches);
