//! Throughput of voxelisation and of every kernel map a MinkUNet needs (5³ stem and 3³
//! submanifold maps at strides 1..16, stride-2 down maps and their transposes) on a 120k-point
//! KITTI-like scan.
//!
//! The scan is ray-cast here from a 64-beam sensor into a street scene (road, sidewalks, terrain,
//! building fronts, parked cars, a truck, pedestrians, trees). The bench also writes it to
//! `bench/out/kitti_like_120k.{bin,label}` (SemanticKITTI encodings, common labels) with the Rust
//! result sizes in `bench/out/kitti_like_120k.rust.json`, for `bench/voxel_compare.py`.

use std::f64::consts::TAU;
use std::fmt::Write as _;
use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use lidar::Dataset;
use lidar::kernel_map::{Coord, KernelMap, UNetMaps, downsample, submanifold, unet_maps};
use lidar::rng::{SplitMix64, mix64};
use lidar::voxel::{VoxelConfig, Voxels, voxelize};

/// A shape the rays can hit, with its common label.
enum Shape {
    /// Horizontal plane z = h.
    Ground { h: f64 },
    /// Axis-aligned box.
    Boxed { min: [f64; 3], max: [f64; 3] },
    /// Vertical cylinder.
    Cylinder { c: [f64; 2], r: f64, z0: f64, z1: f64 },
    /// Sphere.
    Sphere { c: [f64; 3], r: f64 },
}

/// Nearest positive hit distance of a unit ray from the origin.
fn hit(shape: &Shape, d: [f64; 3]) -> Option<f64> {
    const EPS: f64 = 1e-6;
    match *shape {
        Shape::Ground { h } => (d[2] < -EPS).then(|| h / d[2]),
        Shape::Boxed { min, max } => {
            let (mut lo, mut hi) = (0.0f64, f64::INFINITY);
            for a in 0..3 {
                if d[a].abs() < EPS {
                    if 0.0 < min[a] || 0.0 > max[a] {
                        return None;
                    }
                    continue;
                }
                let (t0, t1) = (min[a] / d[a], max[a] / d[a]);
                lo = lo.max(t0.min(t1));
                hi = hi.min(t0.max(t1));
            }
            (lo <= hi && lo > 0.0).then_some(lo)
        }
        Shape::Cylinder { c, r, z0, z1 } => {
            let (a, b) = (d[0] * d[0] + d[1] * d[1], -2.0 * (d[0] * c[0] + d[1] * c[1]));
            let k = c[0] * c[0] + c[1] * c[1] - r * r;
            let disc = b * b - 4.0 * a * k;
            if a < EPS || disc < 0.0 {
                return None;
            }
            let t = (-b - disc.sqrt()) / (2.0 * a);
            let z = t * d[2];
            (t > 0.0 && z >= z0 && z <= z1).then_some(t)
        }
        Shape::Sphere { c, r } => {
            let b = -2.0 * (d[0] * c[0] + d[1] * c[1] + d[2] * c[2]);
            let k = c[0] * c[0] + c[1] * c[1] + c[2] * c[2] - r * r;
            let disc = b * b - 4.0 * k;
            if disc < 0.0 {
                return None;
            }
            let t = (-b - disc.sqrt()) / 2.0;
            (t > 0.0).then_some(t)
        }
    }
}

/// A street scene around a sensor 1.73 m above the road, with common labels.
fn scene(rng: &mut SplitMix64) -> Vec<(Shape, u8)> {
    let g = -1.73;
    let mut s = vec![
        // The road is the plane under everything; kerbs and verges are slabs standing on it.
        (Shape::Ground { h: g }, 7),
        (Shape::Boxed { min: [-80.0, 5.0, g - 1.0], max: [80.0, 8.0, g + 0.12] }, 8),
        (Shape::Boxed { min: [-80.0, -8.0, g - 1.0], max: [80.0, -5.0, g + 0.12] }, 8),
        (Shape::Boxed { min: [-80.0, 8.0, g - 1.0], max: [80.0, 20.0, g + 0.05] }, 9),
        (Shape::Boxed { min: [-80.0, -20.0, g - 1.0], max: [80.0, -8.0, g + 0.05] }, 9),
        // Building fronts (ignored class) on both sides and across the street ends.
        (Shape::Boxed { min: [-80.0, 20.0, g], max: [80.0, 22.0, g + 14.0] }, 0),
        (Shape::Boxed { min: [-80.0, -22.0, g], max: [80.0, -20.0, g + 14.0] }, 0),
        (Shape::Boxed { min: [62.0, -22.0, g], max: [64.0, 22.0, g + 14.0] }, 0),
        (Shape::Boxed { min: [-64.0, -22.0, g], max: [-62.0, 22.0, g + 14.0] }, 0),
    ];
    // Parked cars along both kerbs, a truck, and an oncoming car.
    for side in [-1.0, 1.0] {
        let mut x = -45.0 + rng.range_f64(0.0, 4.0);
        while x < 45.0 {
            let y = side * 3.8;
            s.push((
                Shape::Boxed { min: [x, y - 0.9, g + 0.2], max: [x + 4.3, y + 0.9, g + 1.5] },
                1,
            ));
            x += 4.3 + rng.range_f64(1.5, 9.0);
        }
    }
    s.push((Shape::Boxed { min: [12.0, -2.2, g + 0.3], max: [20.0, 0.3, g + 3.6] }, 4));
    s.push((Shape::Boxed { min: [-14.0, 0.6, g + 0.2], max: [-9.6, 2.4, g + 1.45] }, 1));
    // Pedestrians on the sidewalks, trees on the verges.
    for _ in 0..14 {
        let side = if rng.chance(0.5) { 1.0 } else { -1.0 };
        let c = [rng.range_f64(-40.0, 40.0), side * rng.range_f64(5.5, 7.5)];
        s.push((Shape::Cylinder { c, r: 0.25, z0: g, z1: g + 1.75 }, 6));
    }
    for i in 0..16 {
        let side = if i % 2 == 0 { 1.0 } else { -1.0 };
        let c = [
            -50.0 + 6.5 * f64::from(i) + rng.range_f64(-1.0, 1.0),
            side * rng.range_f64(9.5, 17.0),
        ];
        s.push((Shape::Cylinder { c, r: 0.2, z0: g, z1: g + 3.0 }, 10));
        s.push((Shape::Sphere { c: [c[0], c[1], g + 4.2], r: 1.8 }, 10));
    }
    s
}

/// 64 beams over [−23.6°, 3.2°] × 1875 azimuth steps = 120,000 rays, each a point (the street is
/// closed, every ray hits something), with ±2 cm range noise.
fn kitti_like_cloud() -> (Vec<[f32; 3]>, Vec<u8>) {
    let mut rng = SplitMix64::new(0x006b_6974_7469);
    let shapes = scene(&mut rng);
    let (rows, cols) = (64, 1875);
    let mut pts = Vec::with_capacity(rows * cols);
    let mut labels = Vec::with_capacity(rows * cols);
    for r in 0..rows {
        let pitch = (3.2 - (r as f64 + 0.5) * (26.8 / rows as f64)).to_radians();
        for c in 0..cols {
            let az = c as f64 * TAU / cols as f64;
            let d = [pitch.cos() * az.cos(), pitch.cos() * az.sin(), pitch.sin()];
            let best = shapes
                .iter()
                .filter_map(|(s, l)| hit(s, d).map(|t| (t, *l)))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let (t, l) = best.expect("invariant: the street is closed, every ray hits");
            let t = t + rng.range_f64(-0.02, 0.02);
            pts.push([(t * d[0]) as f32, (t * d[1]) as f32, (t * d[2]) as f32]);
            labels.push(l);
        }
    }
    (pts, labels)
}

/// Packs a coordinate as `bench/voxel_compare.py` does: 16 bits per field, x, y, z biased.
fn key(c: Coord) -> u64 {
    let f = |v: i32| (i64::from(v) + (1 << 15)) as u64;
    ((c[0] as u64) << 48) | (f(c[1]) << 32) | (f(c[2]) << 16) | f(c[3])
}

/// An order- and numbering-independent checksum of a map's pairs, by coordinates: the wrapping
/// sum over pairs of `mix64(key(in)·φ ^ key(out))`. Equal sets of (input, output) coordinate pairs
/// give equal sums in any implementation.
fn pair_hash(m: &KernelMap, cin: &[Coord], cout: &[Coord]) -> String {
    let mut h = 0u64;
    for (&i, &o) in m.input_rows().iter().zip(m.output_rows()) {
        let a = key(cin[i as usize]).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        h = h.wrapping_add(mix64(a ^ key(cout[o as usize])));
    }
    format!("\"{h}\"")
}

/// Writes the cloud and the Rust result sizes for `bench/voxel_compare.py`.
fn export(
    pts: &[[f32; 3]],
    labels: &[u8],
    vox: &Voxels,
    maps: &UNetMaps,
) -> std::io::Result<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../bench/out");
    std::fs::create_dir_all(&dir)?;
    let mut bin = Vec::with_capacity(pts.len() * 16);
    for p in pts {
        for v in p.iter().chain(std::iter::once(&0.0f32)) {
            bin.extend_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(dir.join("kitti_like_120k.bin"), bin)?;
    let lab: Vec<u8> = labels.iter().flat_map(|&l| u32::from(l).to_le_bytes()).collect();
    std::fs::write(dir.join("kitti_like_120k.label"), lab)?;
    let pairs = |m: &KernelMap| m.num_pairs().to_string();
    let lv = &maps.coords;
    let list = |v: Vec<String>| v.join(", ");
    let mut json = String::new();
    // Voxels labelled 0: ignored-class points (building fronts) or mixed labels.
    let ignored = vox.labels.iter().filter(|&&l| l == 0).count();
    let _ = write!(
        json,
        "{{\n  \"points\": {},\n  \"voxels\": {},\n  \"ignore_label_voxels\": {},\n  \"level_voxels\": [{}],\n  \
         \"stem5_pairs\": {},\n  \"subm3_pairs\": [{}],\n  \"down_pairs\": [{}],\n  \"stem5_hash\": {},\n  \"subm3_hash\": [{}],\n  \"down_hash\": [{}]\n}}\n",
        pts.len(),
        vox.len(),
        ignored,
        list(maps.coords.iter().map(|c| c.len().to_string()).collect()),
        pairs(&maps.stem),
        list(maps.subm.iter().map(pairs).collect()),
        list(maps.down.iter().map(pairs).collect()),
        pair_hash(&maps.stem, &lv[0], &lv[0]),
        list(maps.subm.iter().enumerate().map(|(l, m)| pair_hash(m, &lv[l], &lv[l])).collect()),
        list(maps.down.iter().enumerate().map(|(l, m)| pair_hash(m, &lv[l], &lv[l + 1])).collect()),
    );
    std::fs::write(dir.join("kitti_like_120k.rust.json"), json)?;
    Ok(dir)
}

fn with_batch(v: &Voxels) -> Vec<Coord> {
    v.coords.iter().map(|c| [0, c[0], c[1], c[2]]).collect()
}

fn bench(c: &mut Criterion) {
    let (pts, labels) = kitti_like_cloud();
    let cfg = VoxelConfig::paper(Dataset::SemanticKitti);
    let vox = voxelize(&pts, &labels, &cfg).expect("valid cloud");
    let coords = with_batch(&vox);
    let maps = unet_maps(&coords, 4, 5).expect("valid coords");
    match export(&pts, &labels, &vox, &maps) {
        Ok(dir) => eprintln!(
            "cloud: {} points, {} voxels, levels {:?}; written to {}",
            pts.len(),
            vox.len(),
            maps.coords.iter().map(Vec::len).collect::<Vec<_>>(),
            dir.display()
        ),
        Err(e) => eprintln!("could not export the cloud for bench/voxel_compare.py: {e}"),
    }

    let mut g = c.benchmark_group("kitti_like_120k");
    g.throughput(Throughput::Elements(pts.len() as u64));
    g.bench_function("voxelize", |b| b.iter(|| voxelize(black_box(&pts), &labels, &cfg)));
    g.bench_function("stem_subm5_stride1", |b| b.iter(|| submanifold(black_box(&coords), 5)));
    g.bench_function("subm3_stride1", |b| b.iter(|| submanifold(black_box(&coords), 3)));
    g.bench_function("down_stride1to16", |b| {
        b.iter(|| {
            let mut level = coords.clone();
            for _ in 0..4 {
                level = downsample(black_box(&level)).expect("valid").coords;
            }
            level
        })
    });
    g.bench_function("unet_maps", |b| b.iter(|| unet_maps(black_box(&coords), 4, 5)));
    g.bench_function("voxelize_and_unet_maps", |b| {
        b.iter(|| {
            let v = voxelize(black_box(&pts), &labels, &cfg).expect("valid");
            unet_maps(&with_batch(&v), 4, 5)
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
