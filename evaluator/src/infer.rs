//! Inference of a trained MinkUNet over a target split (`shared/spec/method.md`, Backbone and
//! Evaluation): scans in batches, voxelised on the target domain's volume at the run's voxel
//! size (points outside clamped), one forward pass per batch in evaluation mode, argmax per
//! voxel, and each raw point takes its voxel's prediction. Points are scored into a
//! [`Confusion`] against the scans' clean labels (ignore dropped by [`Confusion::add`]).
//!
//! No augmentation and no label noise: the loader's scans are used as they are. Progress goes to
//! a callback after every batch (send it into a channel to watch from another thread), and a
//! cancel flag is checked before every batch. Per-point predictions of chosen scans come back
//! with the matrix, for the figures and the reference export.
//!
//! This module does not pick targets, fetch checkpoints or talk to the network: the evaluator
//! peer does that around it. It is synchronous; callers run it on their own thread.

use std::collections::BTreeSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use lidar::augment::View;
use lidar::batch::{MapConfig, VoxelBatch};
use lidar::voxel::{Volume, VoxelConfig};
use lidar::{DataError, Dataset, NUM_CLASSES, Scan};
use trainer::model::{MinkUNet, NetMaps};
use trainer::sparse::SparseError;

use crate::score::{Confusion, ScoreError};

/// What an inference run needs besides the model and the scans.
#[derive(Clone, Debug, PartialEq)]
pub struct InferConfig {
    /// The grid: the run's voxel size over the target domain's volume.
    pub voxel: VoxelConfig,
    /// Scans per forward pass (1 to 1024).
    pub batch_size: usize,
    /// Indices of the scans whose per-point predictions are returned.
    pub keep: BTreeSet<usize>,
}

impl InferConfig {
    /// The paper's setting for a target dataset: `voxel_size`-metre voxels over the dataset's
    /// volume ([`Volume::of`]), `batch_size` scans a pass, no predictions kept.
    pub fn new(target: Dataset, voxel_size: f32, batch_size: usize) -> Result<Self, InferError> {
        let voxel = VoxelConfig::new(voxel_size, Volume::of(target))
            .map_err(|e| InferError::Config { detail: e.to_string() })?;
        let cfg = InferConfig { voxel, batch_size, keep: BTreeSet::new() };
        cfg.check_batch_size()?;
        Ok(cfg)
    }

    /// The same, also returning the predictions of the scans `indices`.
    pub fn keeping(mut self, indices: impl IntoIterator<Item = usize>) -> Self {
        self.keep.extend(indices);
        self
    }

    fn check_batch_size(&self) -> Result<(), InferError> {
        if self.batch_size == 0 || self.batch_size > 1024 {
            return Err(InferError::Config {
                detail: format!("batch size {}: need 1 to 1024 scans a pass", self.batch_size),
            });
        }
        Ok(())
    }

    fn validate(&self, num_scans: usize) -> Result<(), InferError> {
        self.check_batch_size()?;
        if let Some(&last) = self.keep.last()
            && last >= num_scans
        {
            return Err(InferError::Config {
                detail: format!(
                    "predictions of scan {last} asked for, but the split has {num_scans} scans"
                ),
            });
        }
        Ok(())
    }
}

/// Where an inference run stands, reported after every batch.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InferProgress {
    /// Scans done.
    pub scans_done: usize,
    /// Scans in the split.
    pub total: usize,
    /// Raw points predicted so far.
    pub points: u64,
    /// Time since the run started.
    pub elapsed: Duration,
    /// Raw points per second so far (loading, voxels, forward and scoring).
    pub points_per_s: f64,
}

/// The per-point predictions of one scan.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanPrediction {
    /// The scan's index in the split.
    pub index: usize,
    /// The scan as loaded (clean labels).
    pub scan: Scan,
    /// Predicted common class (1..=10) of each point.
    pub predictions: Vec<u8>,
}

/// What an inference run returns.
#[derive(Clone, Debug)]
pub struct Inference {
    /// Truth × prediction counts over every scored point of the split.
    pub confusion: Confusion,
    /// Scans predicted.
    pub scans: usize,
    /// Raw points predicted (ignored ones included).
    pub points: u64,
    /// The kept scans' predictions, in index order.
    pub kept: Vec<ScanPrediction>,
    /// Wall time of the run.
    pub elapsed: Duration,
}

/// Why inference stopped.
#[derive(Debug, thiserror::Error)]
pub enum InferError {
    /// A setting out of range.
    #[error("inference config: {detail}")]
    Config {
        /// What is wrong, with the value.
        detail: String,
    },
    /// A network that does not fit the protocol (one constant input channel, 10 classes).
    #[error("model has {got} {what}, inference needs {expected}")]
    ModelShape {
        /// `input channels` or `classes`.
        what: &'static str,
        /// What inference needs.
        expected: usize,
        /// What the model has.
        got: usize,
    },
    /// The loader failed on a scan.
    #[error("scan {index}: cannot load: {source}")]
    Load {
        /// The scan's index in the split.
        index: usize,
        /// The loader's error.
        #[source]
        source: DataError,
    },
    /// A loaded scan that cannot be voxelised (e.g. points and labels of different lengths).
    #[error("scan {index}: {source}")]
    BadScan {
        /// The scan's index.
        index: usize,
        /// What is wrong.
        #[source]
        source: DataError,
    },
    /// Voxelisation or kernel maps of a batch failed.
    #[error("scans {first}..={last}: voxels or kernel maps: {source}")]
    Voxels {
        /// First scan of the batch.
        first: usize,
        /// Last scan of the batch.
        last: usize,
        /// The data layer's error.
        #[source]
        source: DataError,
    },
    /// The forward pass refused the batch.
    #[error("scans {first}..={last}: forward pass: {source}")]
    Forward {
        /// First scan of the batch.
        first: usize,
        /// Last scan of the batch.
        last: usize,
        /// The sparse layer's error.
        #[source]
        source: SparseError,
    },
    /// The logits could not be read back from the device.
    #[error("scans {first}..={last}: reading logits back: {detail}")]
    Readback {
        /// First scan of the batch.
        first: usize,
        /// Last scan of the batch.
        last: usize,
        /// The backend's message.
        detail: String,
    },
    /// A NaN or infinite logit: a broken checkpoint.
    #[error("scan {index}: non-finite logit {value} at voxel {voxel}, class {class}")]
    NonFinite {
        /// The scan's index.
        index: usize,
        /// The voxel's row within the scan.
        voxel: usize,
        /// The class (1..=10) of the logit.
        class: usize,
        /// The value.
        value: f32,
    },
    /// The scan's labels could not be scored (a label outside 0..=10).
    #[error("scan {index}: scoring: {source}")]
    Score {
        /// The scan's index.
        index: usize,
        /// The scoring error.
        #[source]
        source: ScoreError,
    },
    /// The cancel flag was set.
    #[error("cancelled after {done} of {total} scans")]
    Cancelled {
        /// Scans done before the flag was seen.
        done: usize,
        /// Scans in the split.
        total: usize,
    },
}

/// Runs `model` over scans `0..num_scans` given by `load`, in batches of `cfg.batch_size`.
///
/// The model is switched to evaluation mode first ([`Module::valid`]: batch norms use their
/// running statistics, parameters leave the autodiff graph), so a batch's predictions do not
/// depend on the other scans in it. `progress` is called after every batch; `cancel` is checked
/// before every batch and ends the run with [`InferError::Cancelled`].
pub fn infer<L, P>(
    model: &MinkUNet,
    cfg: &InferConfig,
    num_scans: usize,
    load: L,
    mut progress: P,
    cancel: &AtomicBool,
) -> Result<Inference, InferError>
where
    L: Fn(usize) -> Result<Scan, DataError>,
    P: FnMut(&InferProgress),
{
    cfg.validate(num_scans)?;
    let model = eval_model(model)?;
    let device = model_device(&model);
    let start = Instant::now();
    let mut out = Inference {
        confusion: Confusion::new(),
        scans: 0,
        points: 0,
        kept: Vec::new(),
        elapsed: Duration::ZERO,
    };
    let mut first = 0;
    while first < num_scans {
        if cancel.load(Ordering::Relaxed) {
            return Err(InferError::Cancelled { done: first, total: num_scans });
        }
        let end = (first + cfg.batch_size).min(num_scans);
        let scans = (first..end)
            .map(|index| load(index).map_err(|source| InferError::Load { index, source }))
            .collect::<Result<Vec<Scan>, _>>()?;
        let refs: Vec<&Scan> = scans.iter().collect();
        let predictions = predict_batch(&model, &device, &refs, first, &cfg.voxel)?;
        for (k, (scan, pred)) in scans.into_iter().zip(predictions).enumerate() {
            let index = first + k;
            out.confusion
                .add(&scan.labels, &pred)
                .map_err(|source| InferError::Score { index, source })?;
            out.points += scan.len() as u64;
            if cfg.keep.contains(&index) {
                out.kept.push(ScanPrediction { index, scan, predictions: pred });
            }
        }
        out.scans = end;
        first = end;
        let elapsed = start.elapsed();
        progress(&InferProgress {
            scans_done: end,
            total: num_scans,
            points: out.points,
            elapsed,
            points_per_s: out.points as f64 / elapsed.as_secs_f64().max(1e-9),
        });
    }
    out.elapsed = start.elapsed();
    tracing::debug!(
        scans = out.scans,
        points = out.points,
        secs = out.elapsed.as_secs_f64(),
        "inference done"
    );
    Ok(out)
}

/// Predicts the points of `scans` in one forward pass: one `Vec` of classes 1..=10 per scan, one
/// entry per point. Errors name scans by their position in `scans`.
pub fn predict(
    model: &MinkUNet,
    scans: &[&Scan],
    voxel: &VoxelConfig,
) -> Result<Vec<Vec<u8>>, InferError> {
    let model = eval_model(model)?;
    let device = model_device(&model);
    predict_batch(&model, &device, scans, 0, voxel)
}

/// The model in evaluation mode, after checking its input and output widths.
fn eval_model(model: &MinkUNet) -> Result<MinkUNet, InferError> {
    // The paper's input feature is the constant 1 on every voxel.
    if model.in_channels() != 1 {
        return Err(InferError::ModelShape {
            what: "input channels",
            expected: 1,
            got: model.in_channels(),
        });
    }
    if model.num_classes() != NUM_CLASSES {
        return Err(InferError::ModelShape {
            what: "classes",
            expected: NUM_CLASSES,
            got: model.num_classes(),
        });
    }
    Ok(model.valid())
}

/// The device the (evaluation-mode) model's parameters live on.
fn model_device(model: &MinkUNet) -> Device {
    model.head.weight.val().device()
}

/// One batch: voxels with per-item batch indices, kernel maps, forward, argmax per voxel, and
/// each point's voxel's class. `first` is the split index of `scans[0]`, for errors.
fn predict_batch(
    model: &MinkUNet,
    device: &Device,
    scans: &[&Scan],
    first: usize,
    voxel: &VoxelConfig,
) -> Result<Vec<Vec<u8>>, InferError> {
    let last = first + scans.len().saturating_sub(1);
    let views = scans
        .iter()
        .enumerate()
        .map(|(k, s)| {
            View::of(&s.points, &s.labels)
                .map_err(|source| InferError::BadScan { index: first + k, source })
        })
        .collect::<Result<Vec<View>, _>>()?;
    let refs: Vec<&View> = views.iter().collect();
    let batch = VoxelBatch::build(&refs, voxel, Some(MapConfig::MINKUNET))
        .map_err(|source| InferError::Voxels { first, last, source })?;
    if batch.coords.is_empty() {
        // Only empty scans: nothing to run the network on.
        return Ok(scans.iter().map(|_| Vec::new()).collect());
    }
    let maps = batch.maps.as_ref().ok_or_else(|| InferError::Voxels {
        first,
        last,
        source: DataError::invalid("kernel maps", "the batch was built without them"),
    })?;
    let maps = NetMaps::new(maps, device);
    let forward = |source| InferError::Forward { first, last, source };
    let input = maps.input(Tensor::ones([batch.coords.len(), 1], device)).map_err(forward)?;
    let logits = model.forward(input, &maps).map_err(forward)?.logits.into_feats();
    let values = logits.into_data().try_into_vec_as::<f32>().map_err(|e| InferError::Readback {
        first,
        last,
        detail: e.to_string(),
    })?;
    let voxel_class = argmax_rows(&values, NUM_CLASSES).map_err(|(row, class, value)| {
        // Name the scan and its own voxel row, not the batch row.
        let item = (0..batch.items()).find(|&t| batch.voxels(t).contains(&row)).unwrap_or(0);
        InferError::NonFinite {
            index: first + item,
            voxel: row - batch.voxel_offsets[item],
            class: class + 1,
            value,
        }
    })?;
    Ok((0..batch.items())
        .map(|t| {
            batch.point_to_voxel[batch.points(t)].iter().map(|&v| voxel_class[v as usize]).collect()
        })
        .collect())
}

/// The class (column + 1) of the largest value of each row of a row-major `[rows, cols]` matrix;
/// ties go to the lower class. A non-finite value is an error `(row, column, value)`.
fn argmax_rows(values: &[f32], cols: usize) -> Result<Vec<u8>, (usize, usize, f32)> {
    values
        .chunks_exact(cols)
        .enumerate()
        .map(|(row, r)| {
            let mut best = 0;
            for (c, &v) in r.iter().enumerate() {
                if !v.is_finite() {
                    return Err((row, c, v));
                }
                if v > r[best] {
                    best = c;
                }
            }
            Ok(best as u8 + 1)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::score::ScoringRule;
    use lidar::ScanEntry;
    use lidar::ScanId;
    use lidar::kernel_map::Coord;
    use lidar::reader::{DatasetReader, Split};
    use lidar::synth::{Domain, SynthSplit};
    use std::collections::HashMap;
    use std::path::{Path, PathBuf};
    use trainer::model::{Depth, MinkUNetConfig};

    fn net(device: &Device, seed: u64) -> MinkUNet {
        MinkUNetConfig::new(Depth::MinkUNet14)
            .with_width(0.125)
            .with_seed(seed)
            .init(device)
            .expect("valid config")
    }

    fn no_progress(_: &InferProgress) {}

    /// The synthetic scans, cut to the points within 12 m so debug-build tests stay quick.
    fn near_scans(domain: Domain, split: &str, n: u32) -> Vec<Scan> {
        let s = SynthSplit::new(domain, split, n, 5).expect("split");
        (0..n as usize)
            .map(|i| {
                let mut scan = s.read(i).expect("generates");
                let keep: Vec<bool> = scan.points.iter().map(|p| p[0].hypot(p[1]) < 12.0).collect();
                let mut k = keep.iter();
                scan.points.retain(|_| *k.next().expect("same length"));
                let mut k = keep.iter();
                scan.remission.retain(|_| *k.next().expect("same length"));
                let mut k = keep.iter();
                scan.labels.retain(|_| *k.next().expect("same length"));
                scan
            })
            .collect()
    }

    /// An independent per-scan reference: voxel coordinates looked up point by point through
    /// `voxel_of` and a hash map (not the voxeliser's point→voxel map), one scan per forward.
    fn reference(model: &MinkUNet, scan: &Scan, cfg: &VoxelConfig) -> Vec<u8> {
        let device = Device::flex();
        let model = model.valid();
        let mut coords: Vec<Coord> = scan
            .points
            .iter()
            .map(|&p| {
                let c = cfg.voxel_of(p);
                [0, c[0], c[1], c[2]]
            })
            .collect();
        coords.sort_unstable();
        coords.dedup();
        let maps = NetMaps::build(&coords, &device).expect("maps");
        let input = maps.input(Tensor::ones([coords.len(), 1], &device)).expect("rows");
        let logits = model.forward(input, &maps).expect("forward").logits.into_feats();
        let values: Vec<f32> = logits.into_data().try_to_vec().expect("f32");
        let row_of: HashMap<Coord, usize> =
            coords.iter().enumerate().map(|(i, c)| (*c, i)).collect();
        scan.points
            .iter()
            .map(|&p| {
                let c = cfg.voxel_of(p);
                let r = row_of[&[0, c[0], c[1], c[2]]];
                let row = &values[r * 10..r * 10 + 10];
                let mut best = 0;
                for k in 1..10 {
                    if row[k] > row[best] {
                        best = k;
                    }
                }
                best as u8 + 1
            })
            .collect()
    }

    /// Batched inference on an autodiff-device model whose batch norms would use batch
    /// statistics in training mode: every point's class equals the one-scan-at-a-time reference,
    /// so the point→voxel mapping, the batch offsets and evaluation mode are all right.
    #[test]
    fn batched_predictions_equal_the_per_scan_reference() {
        let scans = near_scans(Domain::NuScenes, "val", 3);
        let train_device = Device::flex().autodiff();
        let model = net(&train_device, 3);
        let cfg = InferConfig::new(Dataset::NuScenes, 0.2, 2).expect("valid").keeping(0..3);
        let stop = AtomicBool::new(false);
        let out = infer(&model, &cfg, 3, |i| Ok(scans[i].clone()), no_progress, &stop)
            .expect("inference");
        assert_eq!(out.scans, 3);
        assert_eq!(out.kept.len(), 3);
        let mut confusion = Confusion::new();
        for (k, kept) in out.kept.iter().enumerate() {
            assert_eq!(kept.index, k);
            assert_eq!(kept.scan, scans[k]);
            let want = reference(&model, &scans[k], &cfg.voxel);
            assert_eq!(kept.predictions, want, "scan {k}");
            // The test means something only if predictions vary across voxels.
            let distinct: BTreeSet<u8> = want.iter().copied().collect();
            assert!(distinct.len() >= 2, "scan {k}: one class everywhere: {distinct:?}");
            confusion.add(&scans[k].labels, &want).expect("valid");
        }
        assert_eq!(out.confusion, confusion);
        let labelled = scans.iter().flat_map(|s| &s.labels).filter(|&&l| l != 0).count();
        assert_eq!(out.confusion.total(), labelled as u64, "ignore points are dropped");
        assert_eq!(out.points, scans.iter().map(|s| s.len() as u64).sum::<u64>());
        // Batch size 1 and batch size 3 give the same matrix.
        for b in [1, 3] {
            let cfg = InferConfig { batch_size: b, ..cfg.clone() };
            let again = infer(&model, &cfg, 3, |i| Ok(scans[i].clone()), no_progress, &stop)
                .expect("inference");
            assert_eq!(again.confusion, out.confusion, "batch size {b}");
        }
        assert_eq!(
            predict(&model, &[&scans[1]], &cfg.voxel).expect("predicts")[0],
            out.kept[1].predictions
        );
    }

    /// Hand-built points: points of one voxel share a class, a point beyond the volume takes the
    /// class of the boundary voxel it is clamped into, and the ignore point is not scored.
    #[test]
    fn hand_built_scan_points_share_their_voxels_prediction() {
        let device = Device::flex();
        let model = net(&device, 7);
        // A dense 1 m block around (5, 0, -1), so voxels differ in neighbourhood, plus points on
        // the volume's +x face, one of them 30 m outside it.
        let mut points = Vec::new();
        for i in 0..5 {
            for j in 0..5 {
                for k in 0..5 {
                    points.push([
                        4.5 + 0.2 * i as f32,
                        -0.5 + 0.2 * j as f32,
                        -1.5 + 0.2 * k as f32,
                    ]);
                }
            }
        }
        let n_block = points.len();
        points.push([49.95, 0.05, 0.05]);
        points.push([80.0, 0.07, 0.09]); // clamped into the same voxel as the point before
        points.push([49.9, 0.3, 0.05]); // a neighbour voxel
        points.push([4.55, -0.45, -1.45]); // in the block's first voxel
        let mut labels = vec![7u8; points.len()];
        labels[n_block + 1] = 0;
        let scan = Scan {
            id: ScanId { dataset: Dataset::SemanticKitti, sequence: "08".into(), frame: 0 },
            remission: vec![0.0; points.len()],
            points,
            labels,
        };
        let cfg = InferConfig::new(Dataset::SemanticKitti, 0.2, 1).expect("valid").keeping([0]);
        let stop = AtomicBool::new(false);
        let out = infer(&model, &cfg, 1, |_| Ok(scan.clone()), no_progress, &stop).expect("runs");
        let pred = &out.kept[0].predictions;
        assert_eq!(pred.len(), scan.len());
        assert!(pred.iter().all(|p| (1..=10).contains(p)));
        assert_eq!(pred[n_block], pred[n_block + 1], "clamped point shares the face voxel");
        assert_eq!(pred[n_block + 3], pred[0], "same voxel, same class");
        assert_eq!(*pred, reference(&model, &scan, &cfg.voxel));
        assert_eq!(out.confusion.total(), scan.len() as u64 - 1);
        let predicted_drivable =
            pred.iter().enumerate().filter(|&(i, &p)| i != n_block + 1 && p == 7).count();
        assert_eq!(out.confusion.get(7, 7), predicted_drivable as u64);
    }

    fn fixtures() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/fixtures")
    }

    /// The real fixture scans through trainer's readers, on their datasets' volumes.
    #[test]
    fn real_fixture_scans_through_the_readers() {
        let device = Device::flex();
        let model = net(&device, 1);
        let kitti = Split::kitti_sequences(
            Dataset::SemanticKitti,
            &fixtures().join("semantickitti"),
            "fixture",
            &["00".to_string()],
        )
        .expect("lists");
        let fx = fixtures().join("nuscenes");
        let nu = Split::from_entries(
            Dataset::NuScenes,
            "fixture",
            vec![ScanEntry {
                id: ScanId { dataset: Dataset::NuScenes, sequence: "scene-0103".into(), frame: 0 },
                points: fx.join("samples/LIDAR_TOP/n015-2018-08-02-17-16-37+0800__LIDAR_TOP__1533201470948018.pcd.bin"),
                labels: Some(fx.join("lidarseg/v1.0-trainval/5f6c1e0a0c3b444b97e78d2aa3fa34d2_lidarseg.bin")),
            }],
        );
        let stop = AtomicBool::new(false);
        for split in [&kitti as &dyn DatasetReader, &nu] {
            let cfg = InferConfig::new(split.dataset(), 0.2, 4).expect("valid").keeping([0]);
            let out = infer(&model, &cfg, split.len(), |i| split.read(i), no_progress, &stop)
                .expect("inference");
            let scan = split.read(0).expect("reads");
            assert_eq!(out.points, scan.len() as u64);
            let labelled = scan.labels.iter().filter(|&&l| l != 0).count() as u64;
            assert!(labelled > 0 && labelled < scan.len() as u64, "{:?}", split.dataset());
            assert_eq!(out.confusion.total(), labelled);
            assert_eq!(out.kept[0].predictions, reference(&model, &scan, &cfg.voxel));
            let score = out.confusion.score(ScoringRule::AllClasses);
            assert!((0.0..=1.0).contains(&score.miou));
        }
    }

    #[test]
    fn progress_is_reported_and_cancel_stops_between_batches() {
        let scans = near_scans(Domain::Poss, "target", 5);
        let device = Device::flex();
        let model = net(&device, 2);
        let cfg = InferConfig::new(Dataset::SemanticPoss, 0.2, 2).expect("valid");
        let stop = AtomicBool::new(false);
        let mut seen = Vec::new();
        let out = infer(&model, &cfg, 5, |i| Ok(scans[i].clone()), |p| seen.push(*p), &stop)
            .expect("runs");
        assert_eq!(seen.iter().map(|p| p.scans_done).collect::<Vec<_>>(), [2, 4, 5]);
        assert!(seen.iter().all(|p| p.total == 5 && p.points_per_s > 0.0));
        let first_two = (scans[0].len() + scans[1].len()) as u64;
        assert_eq!(seen[0].points, first_two);
        assert_eq!(seen[2].points, out.points);
        // Cancel from the progress callback after the first batch: the second never starts.
        let loads = std::cell::Cell::new(0);
        let err = infer(
            &model,
            &cfg,
            5,
            |i| {
                loads.set(loads.get() + 1);
                Ok(scans[i].clone())
            },
            |_| stop.store(true, Ordering::Relaxed),
            &stop,
        )
        .expect_err("cancelled");
        assert!(matches!(err, InferError::Cancelled { done: 2, total: 5 }), "{err}");
        assert_eq!(loads.get(), 2);
    }

    #[test]
    fn errors_name_the_scan_and_the_cause() {
        let scans = near_scans(Domain::Poss, "target", 3);
        let device = Device::flex();
        let model = net(&device, 2);
        let cfg = InferConfig::new(Dataset::SemanticPoss, 0.2, 2).expect("valid");
        let stop = AtomicBool::new(false);
        let load = |i: usize| {
            if i == 2 {
                Err(DataError::invalid("scan", "disk on fire"))
            } else {
                Ok(scans[i].clone())
            }
        };
        let err = infer(&model, &cfg, 3, load, no_progress, &stop).expect_err("load fails");
        assert!(matches!(err, InferError::Load { index: 2, .. }), "{err}");
        assert!(err.to_string().contains("scan 2") && err.to_string().contains("disk on fire"));

        let mut bad = scans[1].clone();
        bad.labels.pop();
        let err = infer(
            &model,
            &cfg,
            2,
            |i| Ok(if i == 1 { bad.clone() } else { scans[i].clone() }),
            no_progress,
            &stop,
        )
        .expect_err("lengths");
        assert!(matches!(err, InferError::BadScan { index: 1, .. }), "{err}");

        let mut bad = scans[0].clone();
        bad.labels[3] = 12;
        let err =
            infer(&model, &cfg, 1, |_| Ok(bad.clone()), no_progress, &stop).expect_err("label");
        assert!(matches!(err, InferError::Score { index: 0, .. }), "{err}");
        assert!(err.to_string().contains("12"), "{err}");

        let e = InferConfig::new(Dataset::SemanticPoss, 0.2, 0).expect_err("batch 0");
        assert!(e.to_string().contains("batch size 0"), "{e}");
        let e = InferConfig::new(Dataset::SemanticPoss, -1.0, 1).expect_err("voxel size");
        assert!(e.to_string().contains("voxel size"), "{e}");
        let keep = cfg.clone().keeping([3]);
        let e = infer(&model, &keep, 3, |i| Ok(scans[i].clone()), no_progress, &stop)
            .expect_err("keep");
        assert!(e.to_string().contains("scan 3"), "{e}");

        let wide = MinkUNetConfig {
            num_classes: 4,
            ..MinkUNetConfig::new(Depth::MinkUNet14).with_width(0.125)
        }
        .init(&device)
        .expect("valid");
        let e = infer(&wide, &cfg, 1, |i| Ok(scans[i].clone()), no_progress, &stop)
            .expect_err("classes");
        assert!(
            matches!(e, InferError::ModelShape { what: "classes", expected: 10, got: 4 }),
            "{e}"
        );
    }

    #[test]
    fn argmax_takes_the_first_maximum_and_refuses_nan() {
        let v = [0.0, 2.0, 2.0, -1.0, /* row 2 */ 5.0, 1.0, 0.0, 5.0];
        assert_eq!(argmax_rows(&v, 4), Ok(vec![2, 1]));
        let v = [0.0, f32::NAN, 1.0, 0.0];
        assert_eq!(argmax_rows(&v, 2).map_err(|(r, c, _)| (r, c)), Err((0, 1)));
    }

    #[test]
    fn empty_scans_have_no_predictions() {
        let device = Device::flex();
        let model = net(&device, 2);
        let empty = Scan {
            id: ScanId { dataset: Dataset::SemanticPoss, sequence: "03".into(), frame: 0 },
            points: vec![],
            remission: vec![],
            labels: vec![],
        };
        let cfg = InferConfig::new(Dataset::SemanticPoss, 0.2, 2).expect("valid").keeping([0]);
        let stop = AtomicBool::new(false);
        let out = infer(&model, &cfg, 2, |_| Ok(empty.clone()), no_progress, &stop).expect("runs");
        assert_eq!((out.points, out.confusion.total()), (0, 0));
        assert!(out.kept[0].predictions.is_empty());
    }
}
