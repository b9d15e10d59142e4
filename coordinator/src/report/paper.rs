//! The published numbers of the DGLSS-NL paper (`data/paper_tables.json`, embedded in the
//! binary) and the lookup of the published cell that matches one of our configurations.
//!
//! A published row matches when it is in the same table and has the same method, noise ratio
//! and switches (PolarMix, NPN, consistency branch). The switches a published row does not
//! name are those of the paper's recipe for its method ([`Recipe::published`]).
//! Not here: which of our runs form a row (see `table`).

use lidar::Dataset;
use lidar::source::dataset_of;
use protocol::run::{Branch, Domain, Method};
use serde::Deserialize;

/// The file's text, shipped with the binary so a report needs no data folder.
const PAPER_TABLES: &str = include_str!("../../../data/paper_tables.json");

/// Which published table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PaperTable {
    /// Table I: the DGLSS baseline over noise ratios.
    Table1,
    /// Table II: methods by noise ratio.
    Table2,
    /// Table III: per-class IoU.
    Table3,
    /// Table IV: the ablation.
    Table4,
}

/// A domain letter of the paper: K (SemanticKITTI), N (nuScenes), P (SemanticPOSS).
pub type Letter = char;

/// The paper's letter of a domain: that of the dataset it is or imitates (`synthetic-kitti` → K).
#[must_use]
pub fn letter_of(domain: &Domain) -> Letter {
    match dataset_of(domain) {
        Dataset::SemanticKitti => 'K',
        Dataset::NuScenes => 'N',
        Dataset::SemanticPoss => 'P',
    }
}

/// The configuration a published cell belongs to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Recipe {
    /// The training method.
    pub method: Method,
    /// Symmetric noise ratio, 0..1.
    pub noise: f64,
    /// PolarMix strong view.
    pub polarmix: bool,
    /// NPN loss.
    pub npn: bool,
    /// DuNe's consistency branch.
    pub branch: Branch,
}

impl Recipe {
    /// The paper's recipe of `method` at `noise`: PolarMix with DuNe only, NPN with NPN and DuNe,
    /// and DuNe's branch strong up to 20% noise, weak above.
    #[must_use]
    pub fn published(method: Method, noise: f64) -> Recipe {
        let dune = matches!(method, Method::Dune | Method::DuneReleased);
        let branch = match (dune, noise <= 0.2 + 1e-9) {
            (false, _) => Branch::None,
            (true, true) => Branch::Strong,
            (true, false) => Branch::Weak,
        };
        Recipe { method, noise, polarmix: dune, npn: dune || method == Method::Npn, branch }
    }

    pub(crate) fn same(&self, other: &Recipe) -> bool {
        self.method == other.method
            && (self.noise - other.noise).abs() < 1e-9
            && self.polarmix == other.polarmix
            && self.npn == other.npn
            && self.branch == other.branch
    }
}

#[derive(Deserialize)]
struct File {
    source: String,
    table1_baseline_noise: Table1,
    table2_methods: Vec<SummaryRow>,
    table3_per_class: Table3,
    table4_ablation: Vec<AblationRow>,
}

#[derive(Deserialize)]
struct Table1 {
    method: Method,
    noise: Vec<f64>,
    #[serde(rename = "K")]
    k: Vec<f64>,
    #[serde(rename = "N")]
    n: Vec<f64>,
    #[serde(rename = "P")]
    p: Vec<f64>,
}

#[derive(Deserialize)]
struct SummaryRow {
    noise: f64,
    method: Method,
    #[serde(rename = "K")]
    k: f64,
    #[serde(rename = "N")]
    n: f64,
    #[serde(rename = "P")]
    p: f64,
}

#[derive(Deserialize)]
struct Table3 {
    classes: Vec<String>,
    rows: Vec<ClassRow>,
}

#[derive(Deserialize)]
struct ClassRow {
    noise: f64,
    method: Method,
    domain: String,
    #[serde(rename = "mIoU")]
    miou: f64,
    iou: Vec<Option<f64>>,
}

#[derive(Deserialize)]
struct AblationRow {
    row: String,
    noise: f64,
    method: Option<Method>,
    polarmix: Option<bool>,
    npn: Option<bool>,
    branch: Option<Branch>,
    #[serde(rename = "K")]
    k: f64,
    #[serde(rename = "N")]
    n: f64,
    #[serde(rename = "P")]
    p: f64,
}

/// One published row: its recipe, mIoU per domain letter and, for Table III, per-class IoU.
#[derive(Clone, Debug, PartialEq)]
pub struct PaperRow {
    /// The row's name in the paper (Table IV) or a description.
    pub name: String,
    /// Its configuration.
    pub recipe: Recipe,
    /// mIoU % per domain letter.
    pub miou: Vec<(Letter, f64)>,
    /// Table III only: per-class IoU % per domain letter (`None`: not scored there).
    pub iou: Vec<(Letter, Vec<Option<f64>>)>,
}

impl PaperRow {
    /// Published mIoU % on a domain.
    #[must_use]
    pub fn miou_on(&self, letter: Letter) -> Option<f64> {
        self.miou.iter().find(|(l, _)| *l == letter).map(|(_, v)| *v)
    }

    /// Published IoU % of class `class` (0-based) on a domain.
    #[must_use]
    pub fn iou_on(&self, letter: Letter, class: usize) -> Option<f64> {
        self.iou.iter().find(|(l, _)| *l == letter).and_then(|(_, v)| v.get(class).copied()?)
    }
}

/// The published tables.
#[derive(Clone, Debug)]
pub struct Paper {
    /// Where the numbers come from.
    pub source: String,
    /// Class names of Table III, in the common label order.
    pub classes: Vec<String>,
    table1: Vec<PaperRow>,
    table2: Vec<PaperRow>,
    table3: Vec<PaperRow>,
    table4: Vec<PaperRow>,
}

impl Paper {
    /// The embedded numbers.
    ///
    /// # Panics
    /// Never in a build whose tests pass: the file is part of the binary and a test parses it.
    #[must_use]
    pub fn embedded() -> Paper {
        Paper::parse(PAPER_TABLES).expect("invariant: the embedded paper_tables.json parses")
    }

    /// Parses the file's text.
    pub fn parse(text: &str) -> Result<Paper, serde_json::Error> {
        let file: File = serde_json::from_str(text)?;
        let t1 = &file.table1_baseline_noise;
        let table1 = t1
            .noise
            .iter()
            .enumerate()
            .map(|(i, &noise)| PaperRow {
                name: format!("{} {}% noise", t1.method.name(), noise * 100.0),
                recipe: Recipe::published(t1.method, noise),
                miou: [('K', t1.k.get(i)), ('N', t1.n.get(i)), ('P', t1.p.get(i))]
                    .into_iter()
                    .filter_map(|(l, v)| Some((l, *v?)))
                    .collect(),
                iou: Vec::new(),
            })
            .collect();
        let summary = |name: String, recipe: Recipe, k: f64, n: f64, p: f64| PaperRow {
            name,
            recipe,
            miou: vec![('K', k), ('N', n), ('P', p)],
            iou: Vec::new(),
        };
        let table2 = file
            .table2_methods
            .iter()
            .map(|r| {
                let name = format!("{} {}% noise", r.method.name(), r.noise * 100.0);
                summary(name, Recipe::published(r.method, r.noise), r.k, r.n, r.p)
            })
            .collect();
        let mut table3: Vec<PaperRow> = Vec::new();
        for r in &file.table3_per_class.rows {
            let Some(letter) = r.domain.chars().next() else { continue };
            let recipe = Recipe::published(r.method, r.noise);
            let row = match table3.iter_mut().find(|row| row.recipe.same(&recipe)) {
                Some(row) => row,
                None => {
                    table3.push(PaperRow {
                        name: format!("{} {}% noise", r.method.name(), r.noise * 100.0),
                        recipe,
                        miou: Vec::new(),
                        iou: Vec::new(),
                    });
                    table3.last_mut().expect("invariant: just pushed")
                }
            };
            row.miou.push((letter, r.miou));
            row.iou.push((letter, r.iou.clone()));
        }
        let table4 = file
            .table4_ablation
            .iter()
            .map(|r| {
                // The ablation names DGLSS rows by name; the branch rows are DuNe's.
                let method = r.method.unwrap_or(if r.row.contains("DGLSS") {
                    Method::Dglss
                } else {
                    Method::Dune
                });
                let mut recipe = Recipe::published(method, r.noise);
                recipe.polarmix = r.polarmix.unwrap_or(recipe.polarmix);
                recipe.npn = r.npn.unwrap_or(recipe.npn);
                recipe.branch = r.branch.unwrap_or(recipe.branch);
                summary(r.row.clone(), recipe, r.k, r.n, r.p)
            })
            .collect();
        Ok(Paper {
            source: file.source,
            classes: file.table3_per_class.classes,
            table1,
            table2,
            table3,
            table4,
        })
    }

    /// The published row of `table` with the recipe `recipe`, if the paper has one.
    #[must_use]
    pub fn find(&self, table: PaperTable, recipe: &Recipe) -> Option<&PaperRow> {
        let rows = match table {
            PaperTable::Table1 => &self.table1,
            PaperTable::Table2 => &self.table2,
            PaperTable::Table3 => &self.table3,
            PaperTable::Table4 => &self.table4,
        };
        rows.iter().find(|r| r.recipe.same(recipe))
    }
}
