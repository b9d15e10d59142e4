//! Runs a real inference on synthetic-KITTI validation scans and writes what the outside
//! reference (`reference/score.py`) checks: the predictions and ground truth as SemanticKITTI
//! `.label` files, this crate's scores as `scores.json`, and Fig. 3 of the first scan as
//! `fig3.png`.
//!
//! `cargo run -p evaluator --example export_reference -- OUT_DIR [SCANS]`
//!
//! The network is an untrained MinkUNet14 at width 0.25 (no checkpoints exist yet). Its head
//! bias is then set, from one pass over the first scan, to minus each class's mean logit, so that
//! every class is predicted somewhere and the POSS rule's vegetation→terrain merge is exercised:
//! a check of the counting and the arithmetic, not of accuracy.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor};
use evaluator::figure::{self, FigureConfig};
use evaluator::{InferConfig, ScoringRule, export, infer};
use lidar::reader::DatasetReader;
use lidar::synth::{Domain, SynthSplit};
use lidar::voxel::VoxelConfig;
use lidar::voxel::voxelize;
use trainer::model::{Depth, MinkUNet, MinkUNetConfig, NetMaps};

fn main() {
    if let Err(e) = run() {
        eprintln!("export_reference: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = PathBuf::from(args.next().ok_or("usage: export_reference OUT_DIR [SCANS]")?);
    let scans: u32 = match args.next() {
        Some(s) => s.parse().map_err(|e| format!("SCANS {s:?}: {e}"))?,
        None => 3,
    };
    let split = SynthSplit::new(Domain::Kitti, "val", scans, 0)?;
    let device = Device::flex();
    let mut model =
        MinkUNetConfig::new(Depth::MinkUNet14).with_width(0.25).with_seed(1).init(&device)?;
    let cfg = InferConfig::new(split.dataset(), VoxelConfig::PAPER_VOXEL_SIZE, 2)?
        .keeping(0..scans as usize);
    balance_head(&mut model, &split, &cfg, &device)?;

    let stop = AtomicBool::new(false);
    let run = infer(
        &model,
        &cfg,
        split.len(),
        |i| split.read(i),
        |p| eprintln!("{}/{} scans, {:.0} points/s", p.scans_done, p.total, p.points_per_s),
        &stop,
    )?;
    std::fs::create_dir_all(&out)?;
    let report = export(&out, &run)?;
    let first = &run.kept[0];
    let fig = out.join("fig3.png");
    let title = format!("{} val #0, untrained MinkUNet14 w0.25", Domain::Kitti.name());
    figure::write(
        &fig,
        &first.scan,
        &first.predictions,
        &FigureConfig { half_extent: 40.0, pixels: 400, title },
    )?;
    let predicted: Vec<u64> =
        (1..=10).map(|p| (1..=10).map(|t| run.confusion.get(t, p)).sum()).collect();
    println!("scored points predicted as classes 1..=10: {predicted:?}");
    let all = run.confusion.score(ScoringRule::AllClasses);
    let poss = run.confusion.score(ScoringRule::Poss);
    println!(
        "{} scans, {} points ({} scored) -> {}; mIoU {:.4} (all classes), {:.4} (POSS rule); {}",
        report.scans,
        report.points,
        all.points,
        out.display(),
        all.miou,
        poss.miou,
        fig.display()
    );
    Ok(())
}

/// Sets the head bias to minus the mean logit of each class over the voxels of the first scan,
/// so that the untrained network's argmax spreads over the classes.
fn balance_head(
    model: &mut MinkUNet,
    split: &SynthSplit,
    cfg: &InferConfig,
    device: &Device,
) -> Result<(), Box<dyn std::error::Error>> {
    let scan = split.read(0)?;
    let voxels = voxelize(&scan.points, &scan.labels, &cfg.voxel)?;
    let coords: Vec<[i32; 4]> = voxels.coords.iter().map(|c| [0, c[0], c[1], c[2]]).collect();
    let maps = NetMaps::build(&coords, device)?;
    let input = maps.input(Tensor::ones([coords.len(), 1], device))?;
    let logits = model.valid().forward(input, &maps)?.logits.into_feats();
    let mean: Vec<f32> = logits.mean_dim(0).into_data().try_to_vec::<f32>()?;
    let bias: Vec<f32> = mean.iter().map(|m| -m).collect();
    model.head.bias = Some(Param::from_tensor(Tensor::from_floats(bias.as_slice(), device)));
    Ok(())
}
