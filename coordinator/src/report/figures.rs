//! The paper's Fig. 3 for a report (opt-in, `sweep report --figures`): for each row's first run
//! with a final checkpoint and each target, the first evaluation scan's ground truth beside the
//! run's predictions, drawn by [`evaluator::figure`]. An I/O edge: it reads checkpoints from the
//! run folder's artifact store, builds the domain's scans and runs one forward pass per figure
//! on the CPU.

use std::path::Path;

use evaluator::figure::{self, FigureConfig};
use evaluator::infer::{InferConfig, predict};
use lidar::source::{Purpose, Source, dataset_of};
use protocol::Id;
use trainer::train::Checkpoint;

use super::charts::{row_name, slug};
use super::model::Collected;
use crate::scheduler::Snapshot;
use spec::Sweep;

/// One drawn figure.
#[derive(Clone, Debug)]
pub struct Figure {
    /// File stem.
    pub name: String,
    /// What it shows.
    pub caption: String,
    /// The PNG file.
    pub png: Vec<u8>,
}

/// Draws the figures. A figure that cannot be drawn (no checkpoint file, a real dataset not on
/// this machine) is left out with a line in the returned notes, naming why.
#[must_use]
pub fn draw(
    dir: &Path,
    sweep: &Sweep,
    collected: &Collected,
    snapshot: &Snapshot,
) -> (Vec<Figure>, Vec<String>) {
    let mut figures = Vec::new();
    let mut notes = Vec::new();
    let device = match trainer::device::ComputeDevice::parse("cpu").and_then(|d| d.burn()) {
        Ok(d) => d,
        Err(e) => return (figures, vec![format!("qualitative figures: no CPU device: {e}")]),
    };
    let specs: std::collections::HashMap<Id, protocol::run::RunSpec> =
        sweep.runs().map(|r| (Id::from(r.id), r.spec)).collect();
    for (i, g) in collected.groups.iter().enumerate() {
        let final_of = |id: Id| snapshot.runs.iter().find(|r| r.id == id)?.final_checkpoint;
        let Some((run, ckpt)) = g.runs.iter().find_map(|r| Some((r, final_of(r.id)?))) else {
            notes
                .push(format!("{}: no trained run, no qualitative figure", row_name(collected, g)));
            continue;
        };
        let Some(spec) = specs.get(&run.id) else { continue };
        let path = dir.join(crate::artifacts::DIR_NAME).join(ckpt.hash.hex());
        let net = match Checkpoint::load(&path).and_then(|c| c.network(&device)) {
            Ok(net) => net,
            Err(e) => {
                notes.push(format!("{}: {e}", path.display()));
                continue;
            }
        };
        for (t, target) in spec.targets.iter().enumerate() {
            let who =
                format!("{} (seed {}) on {}", row_name(collected, g), run.seed, target.name());
            let drawn = (|| -> Result<Vec<u8>, String> {
                let source =
                    Source::open(target, Purpose::Evaluate, 1, None).map_err(|e| e.to_string())?;
                let scan = source.read(0).map_err(|e| e.to_string())?;
                let cfg = InferConfig::new(dataset_of(target), spec.model.voxel_size as f32, 1)
                    .map_err(|e| e.to_string())?;
                let predictions =
                    predict(&net.unet, &[&scan], &cfg.voxel).map_err(|e| e.to_string())?;
                let first = predictions.first().ok_or("no prediction")?;
                let title = format!("{who}, step {}", ckpt.step);
                let cfg = FigureConfig { half_extent: 40.0, pixels: 360, title };
                let image = figure::render(&scan, first, &cfg).map_err(|e| e.to_string())?;
                image.to_png().map_err(|e| e.to_string())
            })();
            match drawn {
                Ok(png) => figures.push(Figure {
                    name: format!("fig3-{}-{}-t{t}", i + 1, slug(&row_name(collected, g))),
                    caption: format!("Ground truth and predictions, first evaluation scan: {who}"),
                    png,
                }),
                Err(e) => notes.push(format!("{who}: figure not drawn: {e}")),
            }
        }
    }
    (figures, notes)
}
