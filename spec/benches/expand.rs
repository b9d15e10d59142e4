//! Parse, validate and expand a generated 100k-run sweep: the whole cost of `sweep expand` short
//! of printing. Validation resolves every run (combination checks, duplicate detection),
//! then the iteration resolves them again into `RunSpec`s with their ids.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};

/// 10 ratios × 2 methods × 10 learning rates × 50 step counts × 10 seeds = 100 000 runs, with two
/// overrides on every run (DuNe's branch rule).
fn sweep_text() -> String {
    let steps: Vec<String> = (1..=50).map(|i| (i * 100).to_string()).collect();
    format!(
        "name: bench
profile: small
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-nuscenes, synthetic-poss]
base: {{optimizer: {{kind: sgd, momentum: 0.9}}}}
axes:
  - product:
      noise.ratio: [0.0, 0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]
      method: [dglss, dune]
  - product: {{optimizer.lr: [0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0]}}
  - zip: {{steps: [{}]}}
overrides:
  - when: {{method: dune, noise.ratio: {{le: 0.2}}}}
    set: {{branch: strong}}
  - when: {{method: dune, noise.ratio: {{gt: 0.2}}}}
    set: {{branch: weak}}
seeds: 10
",
        steps.join(", ")
    )
}

fn expand(c: &mut Criterion) {
    let text = sweep_text();
    let sweep = spec::parse(&text).expect("the bench sweep is valid");
    assert_eq!(sweep.len(), 100_000);
    let mut group = c.benchmark_group("expand");
    group.sample_size(10);
    group.bench_function("parse_validate_100k", |b| {
        b.iter(|| spec::parse(black_box(&text)).map(|s| s.len()))
    });
    group.bench_function("iterate_100k", |b| {
        b.iter(|| black_box(&sweep).runs().map(|r| r.spec.steps).sum::<u64>())
    });
    group.bench_function("parse_validate_iterate_100k", |b| {
        b.iter(|| {
            let sweep = spec::parse(black_box(&text)).expect("valid");
            sweep.runs().map(|r| r.spec.steps).sum::<u64>()
        });
    });
    group.finish();
}

criterion_group!(benches, expand);
criterion_main!(benches);
