//! Training batches and their loader: several scans with noisy labels, their sparse copies and
//! optional PolarMix views, augmented, voxelised with per-item batch indices, with the point→voxel
//! maps and (optionally) every kernel map the model needs, as plain `Vec`s (the model converts them
//! to tensors; this module does not know burn).
//!
//! [`make_batch`] is the pure core: a function of the config, the batch index and the clean scans.
//! [`Schedule`] says which scans (and PolarMix partners) batch `b` holds, a function of the seed.
//! [`Loader`] runs both on its own thread, ahead of training, through a bounded channel, and stops
//! when dropped. Batch `b` is the same whichever batch the loader started at, so a resumed run sees
//! the same data.

use std::ops::Range;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use super::augment::{GeoTransform, Origin, Sparsity, View};
use super::error::DataError;
use super::kernel_map::{Coord, UNetMaps, unet_maps};
use super::noise::{NoiseConfig, apply_noise};
use super::polarmix::{PolarMixVariant, polarmix_pasting};
use super::rng::SplitMix64;
use super::scan::{Scan, ScanId};
use super::voxel::{VoxelConfig, voxelize};

/// Which kernel maps to build with each voxel batch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MapConfig {
    /// Number of stride-2 stages (4 for MinkUNet: strides 1, 2, 4, 8, 16).
    pub depth: usize,
    /// Stem kernel size (5 for MinkUNet).
    pub stem_kernel: u32,
}

impl MapConfig {
    /// The maps of MinkUNet14/18/34: 5³ stem, four stride-2 stages.
    pub const MINKUNET: MapConfig = MapConfig { depth: 4, stem_kernel: 5 };
}

/// Everything that decides a batch's content.
#[derive(Clone, Debug, PartialEq)]
pub struct BatchConfig {
    /// Scans per batch.
    pub batch_size: usize,
    /// Voxel grid.
    pub voxel: VoxelConfig,
    /// The DGLSS sparse copy of each scan; `None` for no sparse copies.
    pub sparsity: Option<Sparsity>,
    /// The PolarMix strong view of each scan; `None` for no strong view.
    pub polarmix: Option<PolarMixVariant>,
    /// Training-label noise, applied to every loaded scan (and partner) before augmenting.
    pub noise: NoiseConfig,
    /// Kernel maps to build on the loader thread; `None` leaves it to the model.
    pub maps: Option<MapConfig>,
    /// Geometric augmentation on or off (off gives the identity transform).
    pub geometric: bool,
    /// Seed of the batch order, the partners and every augmentation draw.
    pub seed: u64,
    /// Shuffle the scans every epoch (otherwise in index order).
    pub shuffle: bool,
}

impl BatchConfig {
    /// Checks the parts that can be wrong.
    pub fn validate(&self) -> Result<(), DataError> {
        if self.batch_size == 0 || self.batch_size > 1024 {
            return Err(DataError::invalid(
                "batch size",
                format!("{} scans per batch: need 1 to 1024", self.batch_size),
            ));
        }
        self.noise.validate()?;
        if let Some(s) = &self.sparsity {
            s.validate()?;
        }
        Ok(())
    }
}

/// Several point sets voxelised together: item `t`'s voxels carry batch index `t`.
#[derive(Clone, Debug, PartialEq)]
pub struct VoxelBatch {
    /// Voxel coordinates (item, x, y, z), sorted, unique.
    pub coords: Vec<Coord>,
    /// Per-voxel training label (IGNORE where its points disagree).
    pub labels: Vec<u8>,
    /// Points per voxel.
    pub counts: Vec<u32>,
    /// Item `t`'s voxels are rows `voxel_offsets[t]..voxel_offsets[t + 1]`.
    pub voxel_offsets: Vec<usize>,
    /// Item `t`'s points are `point_offsets[t]..point_offsets[t + 1]` of the per-point vectors.
    pub point_offsets: Vec<usize>,
    /// For each point, its voxel's row in `coords`.
    pub point_to_voxel: Vec<u32>,
    /// Per-point training labels.
    pub point_labels: Vec<u8>,
    /// Where each point came from in its item's source scans.
    pub origins: Vec<Origin>,
    /// The kernel maps of these coordinates, when asked for.
    pub maps: Option<UNetMaps>,
}

impl VoxelBatch {
    /// Voxelises `views` as items `0..views.len()`, and builds the kernel maps if asked.
    pub fn build(
        views: &[&View],
        voxel: &VoxelConfig,
        maps: Option<MapConfig>,
    ) -> Result<Self, DataError> {
        let mut b = VoxelBatch {
            coords: Vec::new(),
            labels: Vec::new(),
            counts: Vec::new(),
            voxel_offsets: vec![0],
            point_offsets: vec![0],
            point_to_voxel: Vec::new(),
            point_labels: Vec::new(),
            origins: Vec::new(),
            maps: None,
        };
        for (item, view) in views.iter().enumerate() {
            let v = voxelize(&view.points, &view.labels, voxel)?;
            let base = b.coords.len() as u32;
            b.coords.extend(v.coords.iter().map(|c| [item as i32, c[0], c[1], c[2]]));
            b.labels.extend_from_slice(&v.labels);
            b.counts.extend_from_slice(&v.counts);
            b.point_to_voxel.extend(v.point_to_voxel.iter().map(|&r| r + base));
            b.point_labels.extend_from_slice(&view.labels);
            b.origins.extend_from_slice(&view.origin);
            b.voxel_offsets.push(b.coords.len());
            b.point_offsets.push(b.point_to_voxel.len());
        }
        if let Some(m) = maps {
            b.maps = Some(unet_maps(&b.coords, m.depth, m.stem_kernel)?);
        }
        Ok(b)
    }

    /// Number of items.
    pub fn items(&self) -> usize {
        self.voxel_offsets.len() - 1
    }

    /// The voxel rows of item `t`.
    pub fn voxels(&self, t: usize) -> Range<usize> {
        self.voxel_offsets[t]..self.voxel_offsets[t + 1]
    }

    /// The point range of item `t`.
    pub fn points(&self, t: usize) -> Range<usize> {
        self.point_offsets[t]..self.point_offsets[t + 1]
    }
}

/// One training batch.
///
/// The paper's four views (its Eqs. 8–9): `weak` holds the scans P^wa as items `0..B` and, when
/// sparsity is on, their sparse copies P^ws = A(P^w) as items `B..2B` (copy of scan `i` is item
/// `B + i`); `strong` holds the PolarMix view P^sa of scan `i` as item `i` and, when sparsity is
/// on, its own sparse copy P^ss = A(P^s) as item `B + i` (rows drawn independently of the weak
/// copy's). All views of scan `i` share `transforms[i]`, so their voxels align.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    /// The batch index in the run.
    pub index: u64,
    /// Dataset index of each scan.
    pub scans: Vec<usize>,
    /// Id of each scan.
    pub ids: Vec<ScanId>,
    /// Dataset index of each scan's PolarMix partner (empty without PolarMix).
    pub partners: Vec<usize>,
    /// The geometric transform of each scan.
    pub transforms: Vec<GeoTransform>,
    /// Scans and sparse copies.
    pub weak: VoxelBatch,
    /// PolarMix views and their sparse copies.
    pub strong: Option<VoxelBatch>,
}

/// One scan of a batch, clean, with its dataset index and its PolarMix partner.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// Dataset index.
    pub index: usize,
    /// The clean scan.
    pub scan: Scan,
    /// Dataset index and clean scan of the partner, when PolarMix is on.
    pub partner: Option<(usize, Scan)>,
}

/// Random stream of the augmentation draws of one sample.
const STREAM_AUGMENT: u64 = 0x6175_676d_656e_7421;
/// Random stream of the PolarMix partner choice.
const STREAM_PARTNER: u64 = 0x7061_7274_6e65_7221;
/// Random stream of the epoch shuffles.
const STREAM_EPOCH: u64 = 0x6570_6f63_685f_7368;

/// Builds batch `index` from its clean samples: noise, geometric transform, sparse copy, PolarMix,
/// voxels and kernel maps. A pure function of its arguments.
pub fn make_batch(cfg: &BatchConfig, index: u64, samples: Vec<Sample>) -> Result<Batch, DataError> {
    cfg.validate()?;
    let b = samples.len();
    let mut out_scans = Vec::with_capacity(b);
    let mut ids = Vec::with_capacity(b);
    let mut partners = Vec::new();
    let mut transforms = Vec::with_capacity(b);
    let mut full = Vec::with_capacity(b);
    let mut sparse = Vec::new();
    let mut strong = Vec::new();
    let mut strong_sparse = Vec::new();
    for (slot, s) in samples.into_iter().enumerate() {
        // One stream per augmentation and sample position: switching one augmentation off
        // leaves the draws of the others unchanged.
        let pos = index * cfg.batch_size as u64 + slot as u64;
        let stream =
            |which: u64| SplitMix64::for_stream(cfg.seed, STREAM_AUGMENT.wrapping_add(which), pos);
        let mut scan = s.scan;
        apply_noise(&cfg.noise, &mut scan)?;
        let t = GeoTransform::sample(&mut stream(1));
        let t = if cfg.geometric { t } else { GeoTransform::IDENTITY };
        let view = View::of(&scan.points, &scan.labels)?;
        if let Some(sp) = &cfg.sparsity {
            let mask = sp.sample_rows(&mut stream(2));
            let mut copy = sp.sparse_copy(&view, &mask);
            t.apply(&mut copy.points);
            sparse.push(copy);
        }
        if let Some(variant) = cfg.polarmix {
            let (pi, mut partner) = s.partner.ok_or_else(|| {
                DataError::invalid(
                    "batch sample",
                    format!("scan {} has no PolarMix partner", s.index),
                )
            })?;
            // The diagnostic variant pastes by the partner's clean labels, read before noising.
            let clean_partner = variant.pastes_by_clean_label().then(|| partner.labels.clone());
            apply_noise(&cfg.noise, &mut partner)?;
            let (mut mixed, _) = polarmix_pasting(
                &scan.points,
                &scan.labels,
                &partner.points,
                &partner.labels,
                clean_partner.as_deref().unwrap_or(&partner.labels),
                variant,
                &mut stream(3),
            )?;
            // P^ss = A(P^s): the PolarMix view's own sparse copy, with its own rows (the
            // released loader sparsifies each view it returns independently).
            if let Some(sp) = &cfg.sparsity {
                let mask = sp.sample_rows(&mut stream(4));
                let mut copy = sp.sparse_copy(&mixed, &mask);
                t.apply(&mut copy.points);
                strong_sparse.push(copy);
            }
            t.apply(&mut mixed.points);
            strong.push(mixed);
            partners.push(pi);
        }
        let mut view = view;
        t.apply(&mut view.points);
        full.push(view);
        out_scans.push(s.index);
        ids.push(scan.id);
        transforms.push(t);
    }
    let weak_views: Vec<&View> = full.iter().chain(sparse.iter()).collect();
    let weak = VoxelBatch::build(&weak_views, &cfg.voxel, cfg.maps)?;
    let strong = if cfg.polarmix.is_some() {
        let views: Vec<&View> = strong.iter().chain(strong_sparse.iter()).collect();
        Some(VoxelBatch::build(&views, &cfg.voxel, cfg.maps)?)
    } else {
        None
    };
    Ok(Batch { index, scans: out_scans, ids, partners, transforms, weak, strong })
}

/// Which scans each batch holds: epochs of `num_scans` scans (shuffled per epoch when asked), cut
/// into consecutive batches that may span an epoch boundary; a pure function of the seed.
#[derive(Clone, Debug)]
pub struct Schedule {
    seed: u64,
    num_scans: usize,
    batch_size: usize,
    shuffle: bool,
    epoch: Option<(u64, Vec<usize>)>,
}

impl Schedule {
    /// The schedule of a dataset of `num_scans` scans.
    pub fn new(cfg: &BatchConfig, num_scans: usize) -> Result<Self, DataError> {
        if num_scans == 0 {
            return Err(DataError::invalid("dataset", "no scans to build batches from"));
        }
        Ok(Schedule {
            seed: cfg.seed,
            num_scans,
            batch_size: cfg.batch_size,
            shuffle: cfg.shuffle,
            epoch: None,
        })
    }

    /// The scan order of epoch `e`.
    pub fn epoch_order(&self, e: u64) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.num_scans).collect();
        if self.shuffle {
            SplitMix64::for_stream(self.seed, STREAM_EPOCH, e).shuffle(&mut order);
        }
        order
    }

    /// The dataset indices of batch `b`.
    pub fn scans(&mut self, b: u64) -> Vec<usize> {
        let n = self.num_scans as u64;
        (0..self.batch_size as u64)
            .map(|slot| {
                let pos = b * self.batch_size as u64 + slot;
                let e = pos / n;
                if self.epoch.as_ref().is_none_or(|(have, _)| *have != e) {
                    self.epoch = Some((e, self.epoch_order(e)));
                }
                let (_, order) =
                    self.epoch.as_ref().expect("invariant: epoch order was just cached");
                order[(pos % n) as usize]
            })
            .collect()
    }

    /// The PolarMix partner of the scan `scan` in slot `slot` of batch `b`: uniform over the
    /// other scans (the scan itself when the dataset has only one).
    pub fn partner(&self, b: u64, slot: usize, scan: usize) -> usize {
        if self.num_scans < 2 {
            return scan;
        }
        let pos = b * self.batch_size as u64 + slot as u64;
        let p = SplitMix64::for_stream(self.seed, STREAM_PARTNER, pos)
            .below(self.num_scans as u64 - 1) as usize;
        if p >= scan { p + 1 } else { p }
    }
}

/// Loads the samples of batch `b` through `load` and builds it.
fn load_batch<F>(
    cfg: &BatchConfig,
    schedule: &mut Schedule,
    b: u64,
    load: &F,
    stop: &AtomicBool,
) -> Option<Result<Batch, DataError>>
where
    F: Fn(usize) -> Result<Scan, DataError>,
{
    let mut samples = Vec::with_capacity(cfg.batch_size);
    for (slot, index) in schedule.scans(b).into_iter().enumerate() {
        if stop.load(Ordering::Relaxed) {
            return None;
        }
        let scan = match load(index) {
            Ok(s) => s,
            Err(e) => return Some(Err(e)),
        };
        let partner = match cfg.polarmix {
            Some(_) => {
                let p = schedule.partner(b, slot, index);
                match load(p) {
                    Ok(s) => Some((p, s)),
                    Err(e) => return Some(Err(e)),
                }
            }
            None => None,
        };
        samples.push(Sample { index, scan, partner });
    }
    Some(make_batch(cfg, b, samples))
}

/// What the loader needs besides the batch config.
#[derive(Clone, Debug, PartialEq)]
pub struct LoaderConfig {
    /// Batch content.
    pub batch: BatchConfig,
    /// Number of scans `load` accepts: indices `0..num_scans`.
    pub num_scans: usize,
    /// The batch indices to produce, in order (start later to resume a run).
    pub batches: Range<u64>,
    /// Batches built ahead of the consumer (the channel bound), at least 1.
    pub prefetch: usize,
}

/// Builds batches ahead of training on its own thread, in batch order.
///
/// Yields `Ok(batch)` for each index of `batches`; on the first error it yields that error and
/// ends. Dropping it stops the thread: the thread notices at its next scan load or send, and the
/// drop waits for it.
pub struct Loader {
    rx: Option<Receiver<Result<Batch, DataError>>>,
    stop: Arc<AtomicBool>,
    worker: Option<JoinHandle<()>>,
}

impl Loader {
    /// Starts the loader thread. `load(i)` returns clean scan `i` (a reader, the synthetic
    /// generator, or anything else).
    pub fn spawn<F>(cfg: LoaderConfig, load: F) -> Result<Self, DataError>
    where
        F: Fn(usize) -> Result<Scan, DataError> + Send + 'static,
    {
        cfg.batch.validate()?;
        if cfg.prefetch == 0 {
            return Err(DataError::invalid("loader prefetch", "0 batches ahead: need at least 1"));
        }
        let mut schedule = Schedule::new(&cfg.batch, cfg.num_scans)?;
        let (tx, rx): (SyncSender<Result<Batch, DataError>>, _) = sync_channel(cfg.prefetch);
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let worker = std::thread::Builder::new()
            .name("batch-loader".into())
            .spawn(move || {
                for b in cfg.batches.clone() {
                    let Some(item) = load_batch(&cfg.batch, &mut schedule, b, &load, &flag) else {
                        return;
                    };
                    let failed = item.is_err();
                    // A send error means the consumer is gone: stop quietly.
                    if tx.send(item).is_err() || failed {
                        return;
                    }
                }
            })
            .map_err(|e| DataError::invalid("loader thread", format!("cannot start: {e}")))?;
        Ok(Loader { rx: Some(rx), stop, worker: Some(worker) })
    }
}

impl Iterator for Loader {
    type Item = Result<Batch, DataError>;

    fn next(&mut self) -> Option<Self::Item> {
        let rx = self.rx.as_ref()?;
        match rx.recv() {
            Ok(item) => Some(item),
            Err(_) => {
                // The thread ended: normally after the last batch, or by a panic in `load`.
                self.rx = None;
                let worker = self.worker.take()?;
                match worker.join() {
                    Ok(()) => None,
                    Err(payload) => {
                        let msg = payload
                            .downcast_ref::<&str>()
                            .map(|s| s.to_string())
                            .or_else(|| payload.downcast_ref::<String>().cloned())
                            .unwrap_or_else(|| "non-string panic".into());
                        Some(Err(DataError::invalid("loader thread", format!("panicked: {msg}"))))
                    }
                }
            }
        }
    }
}

impl Drop for Loader {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // Dropping the receiver fails a send the thread may be blocked in.
        self.rx = None;
        if let Some(w) = self.worker.take() {
            // A panic was already reported or is of no interest once the consumer is gone.
            let _ = w.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::augment::Source;
    use crate::kernel_map::submanifold;
    use crate::labels::{Dataset, IGNORE};
    use std::sync::atomic::AtomicUsize;
    use std::time::Duration;

    /// A small deterministic scan: points on rings at several pitches, labels by height band.
    fn toy_scan(i: usize) -> Scan {
        let mut rng = SplitMix64::new(i as u64 + 1000);
        let n = 1500 + (i % 5) * 100;
        let mut points = Vec::with_capacity(n);
        let mut labels = Vec::with_capacity(n);
        for k in 0..n {
            let az = rng.range_f64(-std::f64::consts::PI, std::f64::consts::PI);
            let pitch = rng.range_f64(-23.0, 3.0).to_radians();
            let r = rng.range_f64(2.0, 30.0);
            let p = [
                (r * pitch.cos() * az.cos()) as f32,
                (r * pitch.cos() * az.sin()) as f32,
                (r * pitch.sin()) as f32,
            ];
            points.push(p);
            labels.push(if k % 13 == 0 { IGNORE } else { (k % 10) as u8 + 1 });
        }
        Scan {
            id: ScanId { dataset: Dataset::SemanticKitti, sequence: "00".into(), frame: i as u32 },
            remission: vec![0.0; n],
            points,
            labels,
        }
    }

    fn config() -> BatchConfig {
        BatchConfig {
            batch_size: 3,
            voxel: VoxelConfig::paper(Dataset::SemanticKitti),
            sparsity: Some(Sparsity::SEMANTIC_KITTI),
            polarmix: Some(PolarMixVariant::Paper),
            noise: NoiseConfig::symmetric(0.2, 9),
            maps: Some(MapConfig::MINKUNET),
            geometric: true,
            seed: 42,
            shuffle: true,
        }
    }

    fn loader_config(batches: Range<u64>) -> LoaderConfig {
        LoaderConfig { batch: config(), num_scans: 7, batches, prefetch: 2 }
    }

    fn ok_load(i: usize) -> Result<Scan, DataError> {
        if i >= 7 {
            return Err(DataError::invalid("scan index", format!("{i} of 7")));
        }
        Ok(toy_scan(i))
    }

    #[test]
    fn batch_layout_and_alignment() {
        let cfg = config();
        let mut sched = Schedule::new(&cfg, 7).expect("non-empty");
        let stop = AtomicBool::new(false);
        let batch =
            load_batch(&cfg, &mut sched, 4, &ok_load, &stop).expect("not stopped").expect("valid");
        assert_eq!(batch.scans.len(), 3);
        assert_eq!(batch.weak.items(), 6, "3 scans + 3 sparse copies");
        let strong = batch.strong.as_ref().expect("PolarMix on");
        assert_eq!(strong.items(), 6, "3 PolarMix views + their 3 sparse copies");
        for (i, &s) in batch.scans.iter().enumerate() {
            let clean = toy_scan(s);
            let noisy = crate::noise::noisy_labels(&cfg.noise, clean.id.key(), &clean.labels);
            // The full item holds every point with its noisy label, in order.
            let pr = batch.weak.points(i);
            assert_eq!(pr.len(), clean.len());
            assert_eq!(&batch.weak.point_labels[pr.clone()], &noisy[..]);
            // The sparse copy's points are a subset with the same transformed coordinates: each
            // lands in the same voxel coordinate as its original.
            let sr = batch.weak.points(3 + i);
            assert!(sr.len() < clean.len());
            for p in sr {
                let o = batch.weak.origins[p];
                assert_eq!(o.source, Source::Own);
                let orig = batch.weak.point_offsets[i] + o.index as usize;
                let (cv, co) = (
                    batch.weak.coords[batch.weak.point_to_voxel[p] as usize],
                    batch.weak.coords[batch.weak.point_to_voxel[orig] as usize],
                );
                assert_eq!((cv[0], &cv[1..]), (3 + i as i32, &co[1..]));
                assert_eq!(batch.weak.point_labels[p], noisy[o.index as usize]);
            }
            // Strong view points from A keep A's voxel too.
            for p in strong.points(i) {
                let o = strong.origins[p];
                if o.source == Source::Own {
                    let orig = batch.weak.point_offsets[i] + o.index as usize;
                    let a = strong.coords[strong.point_to_voxel[p] as usize];
                    let b = batch.weak.coords[batch.weak.point_to_voxel[orig] as usize];
                    assert_eq!(&a[1..], &b[1..]);
                }
            }
            // P^ss = A(P^s): a strict subset of the PolarMix view's points (partner and pasted
            // points included), each in the voxel of its point in P^s, with its label.
            let mixed: std::collections::HashMap<_, _> = strong
                .points(i)
                .map(|p| ((strong.origins[p], strong.point_labels[p]), p))
                .collect();
            let copy = strong.points(3 + i);
            assert!(!copy.is_empty() && copy.len() < strong.points(i).len());
            let mut foreign = 0;
            for p in copy {
                let o = strong.origins[p];
                foreign += usize::from(o.source != Source::Own);
                let q = mixed[&(o, strong.point_labels[p])];
                let (cv, cq) = (
                    strong.coords[strong.point_to_voxel[p] as usize],
                    strong.coords[strong.point_to_voxel[q] as usize],
                );
                assert_eq!((cv[0], &cv[1..]), (3 + i as i32, &cq[1..]));
            }
            let mixed_foreign =
                strong.points(i).filter(|&p| strong.origins[p].source != Source::Own).count();
            assert_eq!(foreign > 0, mixed_foreign > 0, "the copy keeps the mixed-in points");
        }
        // The two sparse copies draw their rows independently.
        assert!(
            (0..3).any(|i| strong.points(3 + i).len() != batch.weak.points(3 + i).len()),
            "P^ss kept exactly the rows of P^ws in every scan"
        );
        // Voxel rows of each item carry its batch index and are sorted overall.
        for t in 0..6 {
            assert!(batch.weak.coords[batch.weak.voxels(t)].iter().all(|c| c[0] == t as i32));
        }
        assert!(batch.weak.coords.windows(2).all(|w| w[0] < w[1]));
        let maps = batch.weak.maps.as_ref().expect("maps on");
        assert_eq!(maps.stem, submanifold(&batch.weak.coords, 5).expect("valid"));
        assert_eq!(batch.partners.len(), 3);
        for (s, p) in batch.scans.iter().zip(&batch.partners) {
            assert_ne!(s, p, "a scan mixed with itself");
        }
    }

    #[test]
    fn switching_one_augmentation_off_keeps_the_others() {
        let samples = || {
            (0..2)
                .map(|i| Sample {
                    index: i,
                    scan: toy_scan(i),
                    partner: Some((i + 2, toy_scan(i + 2))),
                })
                .collect::<Vec<_>>()
        };
        let cfg = BatchConfig { maps: None, ..config() };
        let a = make_batch(&cfg, 7, samples()).expect("valid");
        let b = make_batch(&BatchConfig { sparsity: None, ..cfg.clone() }, 7, samples())
            .expect("valid");
        assert_eq!(a.transforms, b.transforms);
        // Without sparsity the strong batch is the PolarMix views alone, drawn as before.
        let (sa, sb) = (a.strong.as_ref().expect("on"), b.strong.as_ref().expect("on"));
        assert_eq!((sa.items(), sb.items()), (4, 2));
        let rows = sa.voxel_offsets[2];
        assert_eq!(&sa.coords[..rows], &sb.coords[..]);
        assert_eq!(&sa.labels[..rows], &sb.labels[..]);
        assert_eq!(&sa.origins[..sa.point_offsets[2]], &sb.origins[..]);
        assert_eq!(b.weak.items(), 2, "no sparse copies");
        let c = make_batch(&BatchConfig { polarmix: None, ..cfg.clone() }, 7, samples())
            .expect("valid");
        assert_eq!(a.weak, c.weak);
        assert!(c.strong.is_none() && c.partners.is_empty());
        let e = make_batch(&cfg, 7, vec![Sample { partner: None, ..samples().remove(0) }])
            .expect_err("PolarMix without a partner");
        assert!(e.to_string().contains("no PolarMix partner"), "{e}");
    }

    #[test]
    fn clean_paste_pastes_the_clean_instances_with_their_noisy_labels() {
        let samples =
            || vec![Sample { index: 0, scan: toy_scan(0), partner: Some((2, toy_scan(2))) }];
        let noise = NoiseConfig::symmetric(0.5, 9);
        let cfg = BatchConfig { maps: None, sparsity: None, noise, ..config() };
        let clean_paste =
            BatchConfig { polarmix: Some(PolarMixVariant::CleanPaste), ..cfg.clone() };
        let paper = make_batch(&cfg, 7, samples()).expect("valid");
        let diag = make_batch(&clean_paste, 7, samples()).expect("valid");
        assert_eq!(paper.weak, diag.weak, "the weak views do not change");
        let partner = toy_scan(2);
        let noisy = crate::noise::noisy_labels(&cfg.noise, partner.id.key(), &partner.labels);
        let pasted = |b: &Batch| -> Vec<(u32, u8)> {
            let s = b.strong.as_ref().expect("PolarMix on");
            s.points(0)
                .filter(|&p| matches!(s.origins[p].source, Source::Pasted(_)))
                .map(|p| (s.origins[p].index, s.point_labels[p]))
                .collect()
        };
        let is_instance = |l: u8| (1..=6).contains(&l);
        let count = |labels: &[u8]| labels.iter().filter(|&&l| is_instance(l)).count();
        // The method pastes the points its noisy labels call instances, with those labels.
        let by_noisy = pasted(&paper);
        assert_eq!(by_noisy.len(), 3 * count(&noisy));
        assert!(by_noisy.iter().all(|&(i, l)| l == noisy[i as usize] && is_instance(l)));
        // The diagnostic pastes the clean instances, still with their noisy labels.
        let by_clean = pasted(&diag);
        assert_eq!(by_clean.len(), 3 * count(&partner.labels));
        assert!(
            by_clean.iter().all(|&(i, l)| {
                is_instance(partner.labels[i as usize]) && l == noisy[i as usize]
            })
        );
        assert_ne!(by_noisy, by_clean, "at 50 % noise the two selections differ");
    }

    #[test]
    fn schedule_covers_each_epoch_once() {
        let mut s = Schedule::new(&config(), 7).expect("non-empty");
        // 7 batches of 3 = 3 epochs of 7.
        let all: Vec<usize> = (0..7).flat_map(|b| s.scans(b)).collect();
        for e in 0..3 {
            let mut epoch = all[e * 7..(e + 1) * 7].to_vec();
            assert_eq!(epoch, s.epoch_order(e as u64));
            epoch.sort_unstable();
            assert_eq!(epoch, (0..7).collect::<Vec<_>>());
        }
        assert_ne!(s.epoch_order(0), s.epoch_order(1), "epochs are reshuffled");
        let plain =
            Schedule::new(&BatchConfig { shuffle: false, ..config() }, 7).expect("non-empty");
        assert_eq!(plain.epoch_order(3), (0..7).collect::<Vec<_>>());
    }

    #[test]
    fn loader_is_deterministic_and_resumable() {
        let a: Vec<Batch> = Loader::spawn(loader_config(0..5), ok_load)
            .expect("starts")
            .collect::<Result<_, _>>()
            .expect("all ok");
        assert_eq!(a.len(), 5);
        assert_eq!(a.iter().map(|b| b.index).collect::<Vec<_>>(), vec![0, 1, 2, 3, 4]);
        let b: Vec<Batch> = Loader::spawn(loader_config(0..5), ok_load)
            .expect("starts")
            .collect::<Result<_, _>>()
            .expect("all ok");
        assert_eq!(a, b);
        let resumed: Vec<Batch> = Loader::spawn(loader_config(3..5), ok_load)
            .expect("starts")
            .collect::<Result<_, _>>()
            .expect("all ok");
        assert_eq!(&a[3..], &resumed[..]);
        let other_seed =
            LoaderConfig { batch: BatchConfig { seed: 43, ..config() }, ..loader_config(0..1) };
        let c =
            Loader::spawn(other_seed, ok_load).expect("starts").next().expect("one").expect("ok");
        assert_ne!(a[0].transforms, c.transforms);
    }

    #[test]
    fn loader_stops_when_dropped() {
        let calls = Arc::new(AtomicUsize::new(0));
        let counter = Arc::clone(&calls);
        let load = move |i: usize| {
            counter.fetch_add(1, Ordering::SeqCst);
            ok_load(i)
        };
        let cfg = LoaderConfig { prefetch: 1, ..loader_config(0..1_000_000) };
        let mut loader = Loader::spawn(cfg, load).expect("starts");
        let first = loader.next().expect("a batch").expect("ok");
        assert_eq!(first.index, 0);
        // Wait (bounded) until the thread has built batch 1 into the channel and batch 2, which
        // blocks in send: 3 batches of 3 scans and 3 partners.
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        while calls.load(Ordering::SeqCst) < 18 && std::time::Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(calls.load(Ordering::SeqCst), 18, "the loader did not run ahead");
        // Drop must unblock the send and join the thread (a hang here fails the test run).
        drop(loader);
        assert_eq!(calls.load(Ordering::SeqCst), 18, "the thread loaded more after being stopped");
    }

    #[test]
    fn load_errors_end_the_stream() {
        let load = |i: usize| {
            if i == 5 {
                Err(DataError::invalid("scan index", "5 is unreadable"))
            } else {
                ok_load(i)
            }
        };
        let cfg = LoaderConfig {
            batch: BatchConfig { shuffle: false, ..config() },
            ..loader_config(0..10)
        };
        let mut loader = Loader::spawn(cfg, load).expect("starts");
        // Batches: [0,1,2] ok, then [3,4,5] fails at scan 5 (or a partner equal to 5 earlier).
        let mut results = Vec::new();
        for item in loader.by_ref() {
            results.push(item);
        }
        let last = results.pop().expect("some item");
        let err = last.expect_err("the failing batch");
        assert!(err.to_string().contains("5 is unreadable"), "{err}");
        assert!(results.iter().all(Result::is_ok));
        assert!(loader.next().is_none());
    }

    #[test]
    fn a_panicking_source_is_an_error_not_a_panic() {
        let load = |_: usize| -> Result<Scan, DataError> { panic!("reader exploded") };
        let mut loader = Loader::spawn(loader_config(0..3), load).expect("starts");
        let err = loader.next().expect("an item").expect_err("the panic");
        assert!(err.to_string().contains("reader exploded"), "{err}");
        assert!(loader.next().is_none());
    }

    #[test]
    fn bad_configs_are_rejected() {
        let e = Loader::spawn(LoaderConfig { num_scans: 0, ..loader_config(0..1) }, ok_load)
            .err()
            .expect("no scans");
        assert!(e.to_string().contains("no scans"), "{e}");
        let e = Loader::spawn(LoaderConfig { prefetch: 0, ..loader_config(0..1) }, ok_load)
            .err()
            .expect("prefetch 0");
        assert!(e.to_string().contains("prefetch"), "{e}");
        let bad = BatchConfig { batch_size: 0, ..config() };
        assert!(bad.validate().is_err());
        let noisy = BatchConfig { noise: NoiseConfig::symmetric(-0.1, 0), ..config() };
        assert!(noisy.validate().expect_err("negative rate").to_string().contains("-0.1"));
    }
}
