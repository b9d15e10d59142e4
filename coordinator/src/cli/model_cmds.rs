//! Taking a trained model out of the tool: `sweep checkpoint export` (a run's network as a
//! SafeTensors file) and `sweep predict` (a network's predictions on a dataset, in that
//! dataset's own label files, with the scores where it has ground truth).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use evaluator::predictions::{self, LabelIds};
use evaluator::{Confusion, InferConfig, ScoringRule};
use lidar::source::{Purpose, Source, dataset_of, split_name};
use protocol::run::{Domain, RealDataset, SyntheticDomain};
use trainer::export::{self as model_export, ExportInfo};
use trainer::model::MinkUNet;
use trainer::train::Checkpoint;

use super::Verbosity;
use super::exit::{input_fault, invalid};

/// `sweep checkpoint …`.
#[derive(Subcommand, Debug)]
pub enum CheckpointCommand {
    /// Write a run's trained MinkUNet as a SafeTensors file (names and shapes: README's
    /// "Taking the model out").
    Export(CheckpointExportArgs),
}

/// Which of a run's checkpoints.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Which {
    /// The network at the last step.
    Final,
    /// The best-validated network (the final one when no earlier step scored higher).
    Best,
}

impl Which {
    fn name(self) -> &'static str {
        match self {
            Which::Final => "final",
            Which::Best => "best",
        }
    }
}

/// Arguments of `sweep checkpoint export`.
#[derive(Args, Debug)]
pub struct CheckpointExportArgs {
    /// The run: an id or id prefix (as `sweep expand` prints it) or a label with one seed.
    run: String,
    /// The run directory (holds sweep.db and artifacts/).
    #[arg(long, value_name = "DIR")]
    run_dir: PathBuf,
    /// The file to write.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Which checkpoint.
    #[arg(long, value_enum, default_value_t = Which::Final)]
    checkpoint: Which,
    /// The sweep file, for stores that do not record theirs.
    #[arg(long, value_name = "FILE")]
    sweep: Option<PathBuf>,
}

/// Runs `sweep checkpoint …`.
pub fn checkpoint(command: CheckpointCommand, verbose: Verbosity) -> Result<ExitCode> {
    match command {
        CheckpointCommand::Export(args) => export(&args, verbose),
    }
}

/// A run's stored network and what it is.
struct Stored {
    unet: MinkUNet,
    info: ExportInfo,
    who: String,
}

/// The checkpoint `which` of the run `selector` names in the run directory `dir`.
fn stored(dir: &Path, sweep: Option<&Path>, selector: &str, which: Which) -> Result<Stored> {
    let sweep = coordinator::report::load_sweep(dir, sweep)?;
    let runs: Vec<spec::Run> = sweep.runs().collect();
    let run = spec::select::select_one(&runs, selector).map_err(invalid)?;
    let who = format!(
        "run {} ({}seed {})",
        spec::select::short_id(run),
        if run.label.is_empty() { String::new() } else { format!("{}, ", run.label) },
        run.spec.seed
    );
    let store = coordinator::store::Store::open(dir)?;
    let snapshot = store.load()?;
    let id = protocol::Id::from(run.id);
    let state = snapshot.runs.iter().find(|r| r.id == id);
    let reference = state.and_then(|r| match which {
        Which::Final => r.final_checkpoint,
        Which::Best => r.best_checkpoint.or(r.final_checkpoint),
    });
    let Some(reference) = reference else {
        let status = state.map_or("not started", |r| r.status.name());
        return Err(invalid(format!(
            "{who} has no {} checkpoint in {} (status: {}); `sweep run` trains it",
            which.name(),
            dir.display(),
            status
        )));
    };
    let path = dir.join(coordinator::artifacts::DIR_NAME).join(reference.hash.hex());
    let checkpoint = Checkpoint::load(&path).map_err(|e| input_fault(e.into()))?;
    let device = cpu()?;
    let unet = checkpoint.network(&device).map_err(|e| input_fault(e.into()))?.unet;
    let info = ExportInfo {
        spec: checkpoint.spec,
        step: checkpoint.step,
        checkpoint: which.name().into(),
    };
    Ok(Stored { unet, info, who })
}

fn cpu() -> Result<burn::tensor::Device> {
    trainer::device::ComputeDevice::parse("cpu")
        .and_then(|d| d.burn())
        .map_err(|e| anyhow::anyhow!("no CPU device: {e}"))
}

/// `sweep checkpoint export RUN --run-dir DIR --out FILE`.
fn export(args: &CheckpointExportArgs, verbose: Verbosity) -> Result<ExitCode> {
    let s = stored(&args.run_dir, args.sweep.as_deref(), &args.run, args.checkpoint)?;
    let bytes = model_export::safetensors_bytes(&s.unet, &s.info)?;
    write_atomically(&args.out, &bytes)?;
    if verbose > Verbosity::Quiet {
        let shapes = model_export::tensor_shapes(&s.unet);
        let values: usize = shapes.iter().map(|(_, d)| d.iter().product::<usize>()).sum();
        eprintln!(
            "exported {} ({} checkpoint, step {}): {} tensors, {} values, {} bytes -> {}",
            s.who,
            s.info.checkpoint,
            s.info.step,
            shapes.len(),
            values,
            bytes.len(),
            args.out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// A temporary file beside `path`, then a rename: a reader never sees half a file.
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot rename into {}", path.display()))
}

/// Which ids `sweep predict` writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum LabelIdsArg {
    /// The dataset's raw ids, as its devkit reads them.
    Raw,
    /// The common labels 0..=10.
    Common,
}

/// Arguments of `sweep predict`.
#[derive(Args, Debug)]
pub struct PredictArgs {
    /// A checkpoint file (from a run directory's artifacts/) or a SafeTensors file written by
    /// `sweep checkpoint export`.
    #[arg(long, value_name = "FILE", required_unless_present = "run", conflicts_with = "run")]
    checkpoint: Option<PathBuf>,
    /// Or a run of a run directory (with --run-dir): an id, id prefix or label with one seed.
    #[arg(long, value_name = "RUN", requires = "run_dir")]
    run: Option<String>,
    /// The run directory of --run.
    #[arg(long, value_name = "DIR", requires = "run")]
    run_dir: Option<PathBuf>,
    /// Which checkpoint of --run.
    #[arg(long = "which", value_enum, default_value_t = Which::Final)]
    which: Which,
    /// The dataset: synthetic-kitti, synthetic-nuscenes, synthetic-poss, or semantickitti,
    /// nuscenes, semanticposs with --path.
    #[arg(long, value_name = "NAME")]
    dataset: String,
    /// Where a real dataset is (its root: sequences/ or samples/ and the devkit tables).
    #[arg(long, value_name = "DIR")]
    path: Option<PathBuf>,
    /// The split. Default: the evaluation split (val; SemanticPOSS: target, sequence 03).
    /// SemanticKITTI's `test` (sequences 11–21) has no labels: its predictions are written for the
    /// benchmark's server and nothing is scored.
    #[arg(long, value_name = "NAME")]
    split: Option<String>,
    /// At most this many scans, evenly spaced over the split (0: all; a synthetic split has
    /// 1,000).
    #[arg(long, value_name = "N", default_value_t = 0)]
    scans: u32,
    /// The output directory.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// The ids written.
    #[arg(long, value_enum, default_value_t = LabelIdsArg::Raw)]
    labels: LabelIdsArg,
}

/// The name of the scores file `sweep predict` writes beside the predictions.
pub const PREDICT_SCORES: &str = "predict.json";

fn domain_of(name: &str, path: Option<&Path>) -> Result<Domain> {
    if let Some(i) = SyntheticDomain::NAMES.iter().position(|n| *n == name) {
        if path.is_some() {
            return Err(invalid(format!("--dataset {name} is generated; it takes no --path")));
        }
        return Ok(Domain::Synthetic(SyntheticDomain::ALL[i]));
    }
    if let Some(i) = RealDataset::NAMES.iter().position(|n| *n == name) {
        let Some(path) = path else {
            return Err(invalid(format!("--dataset {name} needs --path DIR, its root")));
        };
        if !path.is_dir() {
            return Err(invalid(format!("--path {}: no such directory", path.display())));
        }
        return Ok(Domain::Real {
            dataset: RealDataset::ALL[i],
            path: Some(path.display().to_string()),
        });
    }
    let names: Vec<&str> =
        SyntheticDomain::NAMES.iter().chain(RealDataset::NAMES).copied().collect();
    Err(invalid(format!("--dataset {name}: unknown; one of {}", names.join(", "))))
}

/// The network of `--checkpoint FILE` or `--run`.
fn network(args: &PredictArgs) -> Result<(MinkUNet, ExportInfo, String)> {
    if let (Some(run), Some(dir)) = (&args.run, &args.run_dir) {
        let s = stored(dir, None, run, args.which)?;
        return Ok((s.unet, s.info, s.who));
    }
    let path = args.checkpoint.as_ref().expect("clap requires --checkpoint or --run");
    let bytes = std::fs::read(path)
        .map_err(|e| invalid(format!("--checkpoint {}: {e}", path.display())))?;
    let device = cpu()?;
    let who = path.display().to_string();
    if bytes.starts_with(trainer::train::checkpoint::MAGIC) {
        let c = Checkpoint::from_bytes(&bytes)
            .map_err(|e| invalid(format!("--checkpoint {}: {e}", path.display())))?;
        let unet = c.network(&device).map_err(|e| invalid(format!("{who}: {e}")))?.unet;
        let info = ExportInfo { spec: c.spec, step: c.step, checkpoint: "file".into() };
        return Ok((unet, info, who));
    }
    if model_export::is_safetensors(&bytes) {
        let (unet, info) = model_export::from_safetensors(&bytes, &device)
            .map_err(|e| invalid(format!("--checkpoint {who}: {e}")))?;
        return Ok((unet, info, who));
    }
    Err(invalid(format!(
        "--checkpoint {who}: neither a checkpoint (no DGNLCKPT magic) nor a SafeTensors file"
    )))
}

/// `sweep predict`.
pub fn predict(args: &PredictArgs, verbose: Verbosity) -> Result<ExitCode> {
    let domain = domain_of(&args.dataset, args.path.as_deref())?;
    let dataset = dataset_of(&domain);
    let split = args.split.clone().unwrap_or_else(|| split_name(dataset, Purpose::Evaluate).into());
    let source = Source::open_split(&domain, &split, args.scans, None).map_err(|e| {
        input_fault(anyhow::Error::from(e).context(format!("--dataset {}", args.dataset)))
    })?;
    let (unet, info, who) = network(args)?;
    let cfg = InferConfig::new(dataset, info.spec.model.voxel_size as f32, 1)?;
    let ids = match args.labels {
        LabelIdsArg::Raw => LabelIds::Raw,
        LabelIdsArg::Common => LabelIds::Common,
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let started = Instant::now();
    let mut confusion = Confusion::new();
    let mut points = 0u64;
    let progress = verbose > Verbosity::Quiet;
    let terminal = std::io::stderr().is_terminal();
    let labelled = source.labelled();
    for i in 0..source.len() {
        let scan = source.read(i).map_err(|e| input_fault(e.into()))?;
        let predicted = evaluator::infer::predict(&unet, &[&scan], &cfg.voxel)?;
        let classes = predicted.into_iter().next().context("no prediction for the scan")?;
        let label_file = source.label_file(i);
        let relative = predictions::relative_path(&scan.id, label_file.as_deref(), &split)?;
        predictions::write(&args.out, &relative, &predictions::encode(dataset, &classes, ids))?;
        if labelled {
            confusion.add(&scan.labels, &classes)?;
        }
        points += scan.len() as u64;
        let done = i + 1;
        if progress && (terminal || done == source.len() || done % 50 == 0) {
            let end = if terminal && done < source.len() { "\r" } else { "\n" };
            eprint!("predict: {done}/{} scans, {points} points{end}", source.len());
        }
    }
    let rule = ScoringRule::of(dataset);
    let score = labelled.then(|| confusion.score(rule));
    let scores = serde_json::json!({
        "checkpoint": who,
        "step": info.step,
        "run_spec": info.spec,
        "dataset": args.dataset,
        "split": split,
        "labels": match ids { LabelIds::Raw => "raw", LabelIds::Common => "common" },
        "scans": source.len(),
        "points": points,
        "labelled": labelled,
        "rule": format!("{rule:?}"),
        "miou": score.as_ref().map(|s| s.miou),
        "iou": score.as_ref().map(|s| s.iou),
        "scored_points": score.as_ref().map_or(0, |s| s.points),
        "scores": match labelled {
            true => serde_json::from_str::<serde_json::Value>(
                &evaluator::export::scores_json(&confusion, source.len(), points))?,
            false => serde_json::Value::Null,
        },
    });
    let path = args.out.join(PREDICT_SCORES);
    write_atomically(&path, serde_json::to_string_pretty(&scores)?.as_bytes())?;
    if progress {
        let scored = match &score {
            Some(s) => format!("mIoU {:.2} % over {} labelled points", 100.0 * s.miou, s.points),
            None => "the split has no labels, so nothing is scored".to_string(),
        };
        eprintln!(
            "predict: {} scans of {}/{split} in {:.1} s -> {}; {scored} ({})",
            source.len(),
            args.dataset,
            started.elapsed().as_secs_f64(),
            args.out.display(),
            path.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
