//! The resolved configuration of one run: what an assignment carries to a trainer. Every field is
//! filled (the sweep file's defaults and the profile are already applied), so a peer needs nothing
//! else to train the run, and the coordinator derives the run's id from it.
//!
//! Every enum has one spelling, shared by sweep files, JSON and the run id's canonical text:
//! `NAMES` lists them in the order of `ALL`, and serde uses the same strings.

use bincode::{Decode, Encode};
use serde::{Deserialize, Serialize};

/// Gives a field-less enum `ALL`, `NAMES` and `name()`: the spellings sweep files and JSON use.
/// The `match` in `name` is exhaustive, so a variant missing from the list does not compile.
macro_rules! spelled {
    ($ty:ident { $($variant:ident => $name:literal),+ $(,)? }) => {
        impl $ty {
            /// Every variant, in declaration order.
            pub const ALL: &'static [$ty] = &[$($ty::$variant),+];
            /// The spelling of each variant of [`Self::ALL`], at the same index.
            pub const NAMES: &'static [&'static str] = &[$($name),+];
            /// The spelling of this variant in sweep files, JSON and run ids.
            #[must_use]
            pub const fn name(self) -> &'static str {
                match self {
                    $($ty::$variant => $name),+
                }
            }
        }
    };
}

/// Compute size of a run: sets the defaults of steps, batch, model and data sizes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Encode, Decode)]
#[serde(rename_all = "kebab-case")]
pub enum Profile {
    /// Seconds per run, for tests.
    Smoke,
    /// The embedded default, sized for a 2-core box.
    Small,
    /// The paper's network and schedule, for GPU nodes.
    Paper,
}
spelled!(Profile { Smoke => "smoke", Small => "small", Paper => "paper" });

/// A synthetic domain that imitates one of the real datasets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Encode, Decode)]
pub enum SyntheticDomain {
    /// `synthetic-kitti`: 64 beams, suburban streets.
    #[serde(rename = "synthetic-kitti")]
    Kitti,
    /// `synthetic-nuscenes`: 32 beams, dense urban traffic.
    #[serde(rename = "synthetic-nuscenes")]
    NuScenes,
    /// `synthetic-poss`: 40 beams, campus roads.
    #[serde(rename = "synthetic-poss")]
    Poss,
}
spelled!(SyntheticDomain {
    Kitti => "synthetic-kitti",
    NuScenes => "synthetic-nuscenes",
    Poss => "synthetic-poss",
});

/// A real dataset, read from disk in its own layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Encode, Decode)]
pub enum RealDataset {
    /// SemanticKITTI.
    #[serde(rename = "semantickitti")]
    SemanticKitti,
    /// nuScenes-lidarseg.
    #[serde(rename = "nuscenes")]
    NuScenes,
    /// SemanticPOSS.
    #[serde(rename = "semanticposs")]
    SemanticPoss,
}
spelled!(RealDataset {
    SemanticKitti => "semantickitti",
    NuScenes => "nuscenes",
    SemanticPoss => "semanticposs",
});

/// Where a domain's scans come from.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Encode, Decode)]
#[serde(rename_all = "kebab-case")]
pub enum Domain {
    /// Generated on the fly; a pure function of (domain, split, index, seed).
    Synthetic(SyntheticDomain),
    /// Read from disk. `path` is where the sweep file said the data is; a peer started with
    /// `--data-root` looks there instead. The path is not part of the run's identity.
    Real {
        /// Which dataset.
        dataset: RealDataset,
        /// Where the sweep file said it lives, if it said.
        path: Option<String>,
    },
}

impl Domain {
    /// The domain's spelling in sweep files (`synthetic-kitti`, `semantickitti`, ...), without
    /// the path of a real dataset: the path is where the data is, not which data it is.
    #[must_use]
    pub const fn name(&self) -> &'static str {
        match self {
            Domain::Synthetic(domain) => domain.name(),
            Domain::Real { dataset, .. } => dataset.name(),
        }
    }
}

/// The training recipe.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Encode, Decode)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// The DGLSS baseline (L_wce + α·L_SIFC + β·L_SCC).
    Dglss,
    /// TCL adapted to point clouds.
    Tcl,
    /// DISC adapted to point clouds.
    Disc,
    /// The NPN baseline.
    Npn,
    /// DuNe as the paper describes it.
    Dune,
    /// DuNe as the released code computes it.
    DuneReleased,
}
spelled!(Method {
    Dglss => "dglss",
    Tcl => "tcl",
    Disc => "disc",
    Npn => "npn",
    Dune => "dune",
    DuneReleased => "dune-released",
});

/// Which view's set the dual-view feature consistency uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Encode, Decode)]
#[serde(rename_all = "kebab-case")]
pub enum Branch {
    /// No consistency term (every method but DuNe).
    None,
    /// The strong (PolarMix) view's set.
    Strong,
    /// The weak (original scan) view's set.
    Weak,
}
spelled!(Branch { None => "none", Strong => "strong", Weak => "weak" });

/// Which PolarMix to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Encode, Decode)]
#[serde(rename_all = "kebab-case")]
pub enum PolarMixVariant {
    /// The paper's settings.
    Paper,
    /// The released code's effective behaviour.
    Released,
    /// A diagnostic, not a method: the paper's PolarMix, except that the rotate-paste picks the
    /// partner's instance points by their clean label (the pasted points keep their noisy
    /// labels). It reads labels a noisy-label method must not see; it measures what the paste's
    /// selection by noisy labels costs.
    CleanPaste,
}
spelled!(PolarMixVariant { Paper => "paper", Released => "released", CleanPaste => "clean-paste" });

/// The switches of the paper's ablation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Encode, Decode)]
pub struct Components {
    /// PolarMix strong view.
    pub polarmix: bool,
    /// Which PolarMix.
    pub polarmix_variant: PolarMixVariant,
    /// The NPN loss on the strong branch.
    pub npn: bool,
    /// The consistency branch.
    pub branch: Branch,
}

/// Kind of training-label noise.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Encode, Decode)]
#[serde(rename_all = "kebab-case")]
pub enum NoiseKind {
    /// Uniform over the other 9 classes.
    Symmetric,
    /// Class-dependent flips toward similar classes.
    Asymmetric,
}
spelled!(NoiseKind { Symmetric => "symmetric", Asymmetric => "asymmetric" });

/// Label noise on the training labels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Encode, Decode)]
pub struct Noise {
    /// Kind of flips.
    pub kind: NoiseKind,
    /// Flip probability η in [0, 1).
    pub ratio: f64,
    /// Also flip ignored (label 0) points into random classes, as the released code did.
    pub ignored: bool,
    /// Seed of the noise, independent of the training seed.
    pub seed: u64,
}

/// Optimiser family.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Encode, Decode)]
#[serde(rename_all = "kebab-case")]
pub enum OptimizerKind {
    /// SGD with momentum (the paper).
    Sgd,
    /// Adam (the released code).
    Adam,
}
spelled!(OptimizerKind { Sgd => "sgd", Adam => "adam" });

/// Learning-rate schedule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Encode, Decode)]
#[serde(rename_all = "kebab-case")]
pub enum Schedule {
    /// Cosine annealing to zero over the run's steps.
    Cosine,
    /// Constant learning rate.
    Constant,
}
spelled!(Schedule { Cosine => "cosine", Constant => "constant" });

/// The optimiser and its hyper-parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Encode, Decode)]
pub struct Optimizer {
    /// Family.
    pub kind: OptimizerKind,
    /// Initial learning rate.
    pub lr: f64,
    /// Momentum (SGD only).
    pub momentum: f64,
    /// Weight decay.
    pub weight_decay: f64,
    /// Learning-rate schedule.
    pub schedule: Schedule,
}

/// Backbone depth.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Encode, Decode)]
pub enum Arch {
    /// Layers (1,1,1,1,1,1,1,1).
    #[serde(rename = "minkunet14")]
    MinkUNet14,
    /// Layers (2,2,2,2,2,2,2,2).
    #[serde(rename = "minkunet18")]
    MinkUNet18,
    /// Layers (2,3,4,6,2,2,2,2).
    #[serde(rename = "minkunet34")]
    MinkUNet34,
}
spelled!(Arch { MinkUNet14 => "minkunet14", MinkUNet18 => "minkunet18", MinkUNet34 => "minkunet34" });

/// The backbone.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Encode, Decode)]
pub struct Model {
    /// Depth.
    pub arch: Arch,
    /// Multiplier on the paper's channel widths (1.0 = 32..256).
    pub width: f64,
    /// Voxel size in metres.
    pub voxel_size: f64,
}

/// Loss weights; the defaults are the paper's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Encode, Decode)]
pub struct LossWeights {
    /// α on L_SIFC.
    pub sifc: f64,
    /// β on L_SCC.
    pub scc: f64,
    /// λ on the dual-view consistency L_FC.
    pub fc: f64,
    /// μ on the negative-learning term of NPN.
    pub nl: f64,
    /// ν on the (partial-label) cross-entropy of NPN.
    pub pll: f64,
    /// Confidence threshold of the consistency filter.
    pub fc_confidence: f64,
    /// A prediction joins NPN's candidate set when its top probability exceeds this.
    pub npn_confidence: f64,
    /// Where L_wce's class frequencies come from.
    pub class_weights: ClassWeights,
}

impl LossWeights {
    /// The paper's weights and thresholds, with the released code's clean class weights: the
    /// defaults of the sweep keys `loss.*`.
    #[must_use]
    pub fn paper() -> Self {
        LossWeights {
            sifc: 1.0,
            scc: 10.0,
            fc: 2.0,
            nl: 1.0,
            pll: 1.0,
            fc_confidence: 0.7,
            npn_confidence: 0.7,
            class_weights: ClassWeights::Clean,
        }
    }
}

/// Where the class weights of L_wce come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Encode, Decode)]
#[serde(rename_all = "snake_case")]
pub enum ClassWeights {
    /// The source's clean label frequencies: the DGLSS table of a real dataset, or the
    /// generator's clean labels of a synthetic training split (the released code's choice).
    Clean,
    /// The noisy training labels' frequencies (they flatten as the noise grows).
    Noisy,
}
spelled!(ClassWeights { Clean => "clean", Noisy => "noisy" });

/// How much data a run reads.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Encode, Decode)]
pub struct DataSize {
    /// Training scans of the source domain (0 = the whole split).
    pub train_scans: u32,
    /// Evaluation scans per target domain (0 = the whole split).
    pub eval_scans: u32,
}

/// One run, fully resolved. Its id is the coordinator's `run_id` of this value: every field but
/// the real datasets' paths takes part in it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Encode, Decode)]
pub struct RunSpec {
    /// Compute size the defaults came from.
    pub profile: Profile,
    /// The labelled (noisy) source domain.
    pub source: Domain,
    /// Domains evaluated after training, in order (the source's validation split first, usually).
    pub targets: Vec<Domain>,
    /// Training recipe.
    pub method: Method,
    /// Ablation switches.
    pub components: Components,
    /// Training-label noise.
    pub noise: Noise,
    /// Optimiser.
    pub optimizer: Optimizer,
    /// Optimisation steps.
    pub steps: u64,
    /// Scans per batch.
    pub batch: u32,
    /// Save a checkpoint every this many steps.
    pub checkpoint_every: u64,
    /// Score the source's validation split every this many steps and after the last (0 =
    /// never); the best-scoring network is kept beside the final one.
    pub eval_every: u64,
    /// Backbone.
    pub model: Model,
    /// Loss weights.
    pub loss: LossWeights,
    /// Data sizes.
    pub data: DataSize,
    /// Training seed (weights, augmentation, batch order).
    pub seed: u64,
}
