//! `sweep data ...`: generate the synthetic domains in their real datasets' layouts, render a scan
//! as a bird's-eye PNG, and check a split on disk. The work is done by `lidar`; this
//! module parses arguments, reports progress on stderr and names paths in its errors.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};
use lidar::ScanEntry;
use lidar::reader::{DatasetReader, NuScenesOptions, Split};
use lidar::synth::write::{WriteConfig, write_split};
use lidar::synth::{self, Domain};
use lidar::{CLASS_NAMES, Dataset, Scan, ScanId, kitti, nuscenes};
use plot::bev::{BevConfig, render};

use super::exit::{input_fault, invalid};

/// The `data` subcommands.
#[derive(Subcommand, Debug)]
pub enum DataCommand {
    /// Generate a synthetic domain's split and write it in its real dataset's on-disk layout.
    Synth(SynthArgs),
    /// Render one scan (synthetic, or a file on disk) as a bird's-eye PNG coloured by class.
    Show(ShowArgs),
    /// Check every scan of a split on disk and list every bad file.
    Check(CheckArgs),
}

/// Arguments of `sweep data synth`.
#[derive(Args, Debug)]
pub struct SynthArgs {
    /// synthetic-kitti, synthetic-nuscenes or synthetic-poss.
    #[arg(long)]
    pub domain: String,
    /// train or val (synthetic-poss: train or target).
    #[arg(long)]
    pub split: String,
    /// Number of scans.
    #[arg(long)]
    pub count: u32,
    /// Data root to write under.
    #[arg(long)]
    pub out: PathBuf,
    /// Generator seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Generator threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

/// Arguments of `sweep data show`.
#[derive(Args, Debug)]
pub struct ShowArgs {
    /// A synthetic domain to render a scan of (with --split and --index).
    #[arg(long, conflicts_with = "path", required_unless_present = "path", requires_all = ["split", "index"])]
    pub domain: Option<String>,
    /// The synthetic split.
    #[arg(long)]
    pub split: Option<String>,
    /// The scan's index in the split.
    #[arg(long)]
    pub index: Option<u32>,
    /// Generator seed of the synthetic scan.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A points file on disk instead: KITTI/POSS `.bin` (labels from `../labels/<stem>.label`) or
    /// nuScenes `.pcd.bin` (labels through the devkit tables of its data root, or --labels).
    #[arg(long)]
    pub path: Option<PathBuf>,
    /// The label file of --path, when it is not where the layout puts it.
    #[arg(long, requires = "path")]
    pub labels: Option<PathBuf>,
    /// The dataset of --path (default: nuscenes for `.pcd.bin`, semantic-kitti otherwise).
    #[arg(long, value_enum, requires = "path")]
    pub dataset: Option<DatasetArg>,
    /// The PNG to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Metres from the sensor to the picture's edge (default: 50, SemanticPOSS 75).
    #[arg(long)]
    pub range: Option<f32>,
    /// Side of the map in pixels.
    #[arg(long, default_value_t = 1000)]
    pub pixels: u32,
}

/// Arguments of `sweep data check`.
#[derive(Args, Debug)]
pub struct CheckArgs {
    /// The dataset of the root.
    #[arg(long, value_enum)]
    pub dataset: DatasetArg,
    /// The data root (the folder holding `sequences/`, or nuScenes' `samples/` and `v1.0-*`).
    #[arg(long)]
    pub root: PathBuf,
    /// The split (SemanticKITTI train/val/test, SemanticPOSS target/train/all, nuScenes any name
    /// with a scene list).
    #[arg(long)]
    pub split: String,
    /// nuScenes scene list: a text file of names or the devkit's splits.py (default:
    /// `<root>/splits/<split>.txt`, else `<root>/splits.py`).
    #[arg(long)]
    pub scenes: Option<PathBuf>,
    /// Read every scan in full, not only the file sizes.
    #[arg(long)]
    pub deep: bool,
}

/// A real dataset, as named on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DatasetArg {
    /// SemanticKITTI.
    SemanticKitti,
    /// nuScenes-lidarseg.
    Nuscenes,
    /// SemanticPOSS.
    SemanticPoss,
}

impl DatasetArg {
    fn dataset(self) -> Dataset {
        match self {
            DatasetArg::SemanticKitti => Dataset::SemanticKitti,
            DatasetArg::Nuscenes => Dataset::NuScenes,
            DatasetArg::SemanticPoss => Dataset::SemanticPoss,
        }
    }
}

/// Runs a `data` subcommand.
pub fn run(command: DataCommand) -> anyhow::Result<ExitCode> {
    match command {
        DataCommand::Synth(args) => synth_cmd(&args),
        DataCommand::Show(args) => show_cmd(&args),
        DataCommand::Check(args) => check_cmd(&args),
    }
}

fn synth_cmd(args: &SynthArgs) -> anyhow::Result<ExitCode> {
    let domain = Domain::from_name(&args.domain).map_err(|e| invalid(e.to_string()))?;
    domain.check_split(&args.split)?;
    if args.count == 0 {
        return Err(invalid("--count must be at least 1"));
    }
    let threads =
        args.threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let cfg = WriteConfig {
        root: args.out.clone(),
        domain,
        split: args.split.clone(),
        count: args.count,
        seed: args.seed,
        threads: threads.max(1),
    };
    let start = Instant::now();
    let mut last_print = Instant::now();
    let mut stderr = std::io::stderr();
    let label = format!("{} {}", domain.name(), args.split);
    let report = write_split(&cfg, &mut |done, total| {
        // One progress line, redrawn at most ten times a second and at the end.
        if done == total || last_print.elapsed().as_millis() >= 100 {
            last_print = Instant::now();
            let rate = f64::from(done) / start.elapsed().as_secs_f64().max(1e-9);
            let _ = write!(stderr, "\r{label}: {done}/{total} scans ({rate:.1} scans/s)");
            let _ = stderr.flush();
        }
    })
    .with_context(|| format!("writing {label} to {}", args.out.display()))?;
    let _ = writeln!(stderr);
    let secs = start.elapsed().as_secs_f64();
    println!(
        "wrote {} scans of {} to {} in {secs:.1} s ({:.1} scans/s, {} threads)",
        report.scans,
        label,
        args.out.display(),
        f64::from(report.scans) / secs.max(1e-9),
        cfg.threads
    );
    println!("points per scan: {:.0}", report.points as f64 / f64::from(report.scans.max(1)));
    println!("class fractions:");
    let total = report.points.max(1) as f64;
    for (i, name) in std::iter::once("ignore").chain(CLASS_NAMES).enumerate() {
        println!("  {name:<17}{:>7.3}", report.class_points[i] as f64 / total);
    }
    Ok(ExitCode::SUCCESS)
}

fn show_cmd(args: &ShowArgs) -> anyhow::Result<ExitCode> {
    let (scan, title, dataset) = match (&args.domain, &args.path) {
        (Some(name), _) => {
            let domain = Domain::from_name(name).map_err(|e| invalid(e.to_string()))?;
            let split = args.split.as_deref().ok_or_else(|| invalid("--domain needs --split"))?;
            let index = args.index.ok_or_else(|| invalid("--domain needs --index"))?;
            let s = synth::generate(domain, split, index, args.seed)?;
            (s.scan, format!("{name} {split} #{index} seed {}", args.seed), domain.dataset())
        }
        (None, Some(path)) => {
            let (scan, dataset) =
                read_path(path, args.labels.as_deref(), args.dataset).map_err(input_fault)?;
            let name =
                path.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned());
            (scan, name, dataset)
        }
        (None, None) => return Err(invalid("give --domain with --split and --index, or --path")),
    };
    let half_extent =
        args.range.unwrap_or(if dataset == Dataset::SemanticPoss { 75.0 } else { 50.0 });
    if !(half_extent > 0.0 && half_extent.is_finite()) {
        return Err(invalid(format!(
            "--range must be a positive number of metres, got {half_extent}"
        )));
    }
    if !(64..=8192).contains(&args.pixels) {
        return Err(invalid(format!("--pixels must be between 64 and 8192, got {}", args.pixels)));
    }
    let img = render(&scan, &BevConfig { half_extent, pixels: args.pixels, title })?;
    let png = img.to_png()?;
    std::fs::write(&args.out, png).with_context(|| format!("writing {}", args.out.display()))?;
    println!("wrote {} ({}x{}, {} points)", args.out.display(), img.width, img.height, scan.len());
    Ok(ExitCode::SUCCESS)
}

/// Reads a scan from a points file, finding its labels the way its layout does.
fn read_path(
    path: &Path,
    labels: Option<&Path>,
    dataset: Option<DatasetArg>,
) -> anyhow::Result<(Scan, Dataset)> {
    let name = path.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let dataset = match dataset {
        Some(d) => d.dataset(),
        None if name.ends_with(".pcd.bin") => Dataset::NuScenes,
        None => Dataset::SemanticKitti,
    };
    let stem = name.split('.').next().unwrap_or("");
    let id = ScanId { dataset, sequence: "given".into(), frame: stem.parse().unwrap_or(0) };
    let scan = match dataset {
        Dataset::NuScenes => {
            let labels = match labels {
                Some(l) => l.to_path_buf(),
                None => nuscenes_labels_of(path)?,
            };
            nuscenes::read_pair(id, path, &labels).with_context(|| {
                format!("reading {} with labels {}", path.display(), labels.display())
            })?
        }
        d => {
            let labels = labels.map_or_else(|| kitti::label_path_for(path), Path::to_path_buf);
            kitti::read_pair(d, id, path, &labels).with_context(|| {
                format!("reading {} with labels {}", path.display(), labels.display())
            })?
        }
    };
    Ok((scan, dataset))
}

/// The lidarseg file of a nuScenes points file, through the tables of its data root
/// (`<root>/samples/LIDAR_TOP/<file>`).
fn nuscenes_labels_of(points: &Path) -> anyhow::Result<PathBuf> {
    let abs =
        std::fs::canonicalize(points).with_context(|| format!("opening {}", points.display()))?;
    let root = abs.parent().and_then(Path::parent).and_then(Path::parent).with_context(|| {
        format!("{} is not under <root>/samples/LIDAR_TOP; pass --labels", points.display())
    })?;
    let version = nuscenes::find_version(root)
        .with_context(|| format!("{}: pass --labels", points.display()))?;
    let dir = nuscenes::Tables::dir(root, version);
    let tables = nuscenes::Tables::load(&dir)?;
    let entries: Vec<ScanEntry> = tables.join(root, &dir, None)?;
    entries.into_iter().find(|e| e.points == abs).and_then(|e| e.labels).with_context(|| {
        format!(
            "{}: no lidarseg row of {} pairs with this file; pass --labels",
            points.display(),
            dir.display()
        )
    })
}

fn check_cmd(args: &CheckArgs) -> anyhow::Result<ExitCode> {
    let dataset = args.dataset.dataset();
    let nu = NuScenesOptions { version: None, scene_list: args.scenes.clone() };
    let split = Split::open(dataset, &args.root, &args.split, &nu)
        .with_context(|| format!("opening split {} of {}", args.split, args.root.display()))
        .map_err(input_fault)?;
    let report = split.check(args.deep);
    for p in &report.problems {
        match p.index {
            Some(i) => {
                eprintln!("bad scan {i} ({}): {}", split.entries()[i].points.display(), p.error)
            }
            None => eprintln!("bad split: {}", p.error),
        }
    }
    println!(
        "{} {}: {} scans, {} points in good scans, {} problems",
        dataset.letter(),
        args.split,
        split.len(),
        report.points,
        report.problems.len()
    );
    Ok(if report.is_ok() { ExitCode::SUCCESS } else { ExitCode::from(super::exit::INVALID) })
}
