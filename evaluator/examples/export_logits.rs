//! The voxel logits of an exported network on one scan, for `bench/spconv_logits.py`, which
//! loads the same SafeTensors file into its spconv MinkUNet and compares.
//!
//! `cargo run --release -p evaluator --example export_logits -- MODEL.safetensors OUT_DIR`
//!
//! Writes, for scan 0 of synthetic-kitti's val split voxelised at the run's voxel size:
//! `coords.i32` (N × [batch, x, y, z], little-endian i32, sorted as the network sees them) and
//! `logits.f32` (N × 10, little-endian f32), the network in evaluation mode on the constant
//! input feature 1.

use std::path::PathBuf;

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use evaluator::InferConfig;
use lidar::reader::DatasetReader;
use lidar::synth::{Domain, SynthSplit};
use lidar::voxel::voxelize;
use trainer::model::NetMaps;

fn main() {
    if let Err(e) = run() {
        eprintln!("export_logits: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: export_logits MODEL.safetensors OUT_DIR";
    let model = PathBuf::from(args.next().ok_or(usage)?);
    let out = PathBuf::from(args.next().ok_or(usage)?);
    let device = Device::flex();
    let (unet, info) = trainer::export::from_safetensors(&std::fs::read(&model)?, &device)?;
    let split = SynthSplit::new(Domain::Kitti, "val", 1, 0)?;
    let scan = split.read(0)?;
    let cfg = InferConfig::new(split.dataset(), info.spec.model.voxel_size as f32, 1)?;
    let voxels = voxelize(&scan.points, &scan.labels, &cfg.voxel)?;
    let coords: Vec<[i32; 4]> = voxels.coords.iter().map(|c| [0, c[0], c[1], c[2]]).collect();
    let maps = NetMaps::build(&coords, &device)?;
    let input = maps.input(Tensor::ones([coords.len(), 1], &device))?;
    let logits = unet.valid().forward(input, &maps)?.logits.into_feats();
    let logits: Vec<f32> = logits.into_data().try_to_vec::<f32>()?;
    std::fs::create_dir_all(&out)?;
    let c: Vec<u8> = coords.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(out.join("coords.i32"), c)?;
    std::fs::write(
        out.join("logits.f32"),
        logits.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>(),
    )?;
    println!("{} voxels, {} logits -> {}", coords.len(), logits.len(), out.display());
    Ok(())
}
