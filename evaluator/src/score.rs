//! The paper's scoring protocol (`shared/spec/method.md`, Evaluation).
//!
//! A [`Confusion`] matrix is accumulated over all points of a split (points whose ground truth is
//! ignore are dropped); [`Confusion::score`] turns it into per-class IoU and mIoU under a
//! [`ScoringRule`]; [`means`] combines per-domain mIoU into AM and HM under either definition
//! the paper's tables use.

/// Number of scored common classes (labels 1..=10).
pub const CLASSES: usize = 10;

/// Common labels of the "things" classes (car … pedestrian); the rest are "stuff".
pub const THINGS: [u8; 6] = [1, 2, 3, 4, 5, 6];

/// Bad input to scoring.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ScoreError {
    /// Ground truth and predictions of different lengths.
    #[error("{truth} ground-truth labels but {predictions} predictions")]
    LengthMismatch {
        /// Ground-truth count.
        truth: usize,
        /// Prediction count.
        predictions: usize,
    },
    /// A label outside the common set.
    #[error("{what} label {label} at point {index} is outside 0..=10")]
    LabelOutOfRange {
        /// `ground-truth` or `prediction`.
        what: &'static str,
        /// The label.
        label: u8,
        /// Where.
        index: usize,
    },
    /// A prediction of the ignore class, which the network cannot emit.
    #[error("prediction 0 (ignore) at point {index}: predictions must be classes 1..=10")]
    IgnorePredicted {
        /// Where.
        index: usize,
    },
    /// A matrix from the wire with the wrong shape.
    #[error("confusion matrix with {classes} classes and {counts} counts, expected 10 and 100")]
    BadShape {
        /// Claimed classes.
        classes: u16,
        /// Counts present.
        counts: usize,
    },
}

/// Which classes are scored on a domain.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScoringRule {
    /// All 10 common classes (SemanticKITTI, nuScenes).
    AllClasses,
    /// SemanticPOSS: vegetation predictions are merged into terrain first (POSS's "plants" covers
    /// both), then only car, bicycle, pedestrian, drivable-surface and terrain are scored.
    Poss,
}

impl ScoringRule {
    /// The rule of a domain following `dataset`'s label set: SemanticPOSS's rules for
    /// SemanticPOSS (and its synthetic twin), all classes elsewhere.
    pub fn of(dataset: lidar::Dataset) -> ScoringRule {
        match dataset {
            lidar::Dataset::SemanticPoss => ScoringRule::Poss,
            lidar::Dataset::SemanticKitti | lidar::Dataset::NuScenes => ScoringRule::AllClasses,
        }
    }

    /// The common labels scored under this rule.
    pub fn scored(self) -> &'static [u8] {
        match self {
            ScoringRule::AllClasses => &[1, 2, 3, 4, 5, 6, 7, 8, 9, 10],
            ScoringRule::Poss => &[1, 2, 6, 7, 9],
        }
    }
}

/// Counts of (ground truth, prediction) pairs over classes 1..=10.
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub struct Confusion {
    /// `counts[truth - 1][prediction - 1]`.
    counts: [[u64; CLASSES]; CLASSES],
}

impl Confusion {
    /// An empty matrix.
    pub fn new() -> Confusion {
        Confusion::default()
    }

    /// Adds one scan's points. Points whose ground truth is 0 (ignore) are dropped; predictions
    /// must be 1..=10. Nothing is added when the input is invalid.
    pub fn add(&mut self, truth: &[u8], predictions: &[u8]) -> Result<(), ScoreError> {
        if truth.len() != predictions.len() {
            return Err(ScoreError::LengthMismatch {
                truth: truth.len(),
                predictions: predictions.len(),
            });
        }
        for (index, (&t, &p)) in truth.iter().zip(predictions).enumerate() {
            if usize::from(t) > CLASSES {
                return Err(ScoreError::LabelOutOfRange { what: "ground-truth", label: t, index });
            }
            if usize::from(p) > CLASSES {
                return Err(ScoreError::LabelOutOfRange { what: "prediction", label: p, index });
            }
            if p == 0 {
                return Err(ScoreError::IgnorePredicted { index });
            }
        }
        for (&t, &p) in truth.iter().zip(predictions) {
            if t != 0 {
                self.counts[usize::from(t) - 1][usize::from(p) - 1] += 1;
            }
        }
        Ok(())
    }

    /// Adds another matrix (e.g. from another batch or another evaluator).
    pub fn merge(&mut self, other: &Confusion) {
        for (row, other_row) in self.counts.iter_mut().zip(&other.counts) {
            for (count, other_count) in row.iter_mut().zip(other_row) {
                *count += other_count;
            }
        }
    }

    /// The count of points with ground truth `truth` predicted as `prediction` (both 1..=10).
    pub fn get(&self, truth: u8, prediction: u8) -> u64 {
        self.counts[usize::from(truth) - 1][usize::from(prediction) - 1]
    }

    /// Total points counted.
    pub fn total(&self) -> u64 {
        self.counts.iter().flatten().sum()
    }

    /// The wire form.
    pub fn to_wire(&self) -> protocol::ConfusionMatrix {
        protocol::ConfusionMatrix {
            classes: CLASSES as u16,
            counts: self.counts.iter().flatten().copied().collect(),
        }
    }

    /// From the wire form, checking its shape.
    pub fn from_wire(matrix: &protocol::ConfusionMatrix) -> Result<Confusion, ScoreError> {
        if usize::from(matrix.classes) != CLASSES || matrix.counts.len() != CLASSES * CLASSES {
            return Err(ScoreError::BadShape {
                classes: matrix.classes,
                counts: matrix.counts.len(),
            });
        }
        let mut confusion = Confusion::new();
        for (i, count) in matrix.counts.iter().enumerate() {
            confusion.counts[i / CLASSES][i % CLASSES] = *count;
        }
        Ok(confusion)
    }

    /// Per-class IoU and the means under `rule`.
    pub fn score(&self, rule: ScoringRule) -> DomainScore {
        let mut counts = self.counts;
        if rule == ScoringRule::Poss {
            // Vegetation predictions count as terrain.
            for row in &mut counts {
                row[8] += row[9];
                row[9] = 0;
            }
        }
        let mut iou = [None; CLASSES];
        for &class in rule.scored() {
            let c = usize::from(class) - 1;
            let tp = counts[c][c];
            let fn_ = counts[c].iter().sum::<u64>() - tp;
            let fp = counts.iter().map(|row| row[c]).sum::<u64>() - tp;
            let union = tp + fp + fn_;
            // An included class with an empty union scores 0, as the paper's protocol says.
            iou[c] = Some(if union == 0 { 0.0 } else { tp as f64 / union as f64 });
        }
        let mean_of = |filter: &dyn Fn(u8) -> bool| {
            let values: Vec<f64> = (1..=CLASSES as u8)
                .filter(|&c| filter(c))
                .filter_map(|c| iou[usize::from(c) - 1])
                .collect();
            if values.is_empty() {
                None
            } else {
                Some(values.iter().sum::<f64>() / values.len() as f64)
            }
        };
        DomainScore {
            iou,
            miou: mean_of(&|_| true).unwrap_or(0.0),
            things: mean_of(&|c| THINGS.contains(&c)),
            stuff: mean_of(&|c| !THINGS.contains(&c)),
            points: self.total(),
        }
    }
}

/// The scores of one domain, as fractions in [0, 1].
#[derive(Clone, Debug, PartialEq)]
pub struct DomainScore {
    /// IoU of classes 1..=10; `None` where the rule does not score the class.
    pub iou: [Option<f64>; CLASSES],
    /// Mean IoU over the scored classes.
    pub miou: f64,
    /// Mean IoU over the scored "things" classes.
    pub things: Option<f64>,
    /// Mean IoU over the scored "stuff" classes.
    pub stuff: Option<f64>,
    /// Points scored.
    pub points: u64,
}

/// Which domains AM and HM are taken over.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeanDefinition {
    /// The paper's summary columns in most rows: K→K and K→N only, P excluded.
    SourceAndNuScenes,
    /// Every evaluated domain.
    AllDomains,
}

/// Arithmetic and harmonic mean of some domains' mIoU.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Means {
    /// Arithmetic mean.
    pub am: f64,
    /// Harmonic mean (0 when any value is 0).
    pub hm: f64,
}

/// AM and HM of `values`; `None` when there are none.
pub fn means(values: &[f64]) -> Option<Means> {
    if values.is_empty() {
        return None;
    }
    let n = values.len() as f64;
    let am = values.iter().sum::<f64>() / n;
    let hm = if values.iter().any(|v| *v <= 0.0) {
        0.0
    } else {
        n / values.iter().map(|v| 1.0 / v).sum::<f64>()
    };
    Some(Means { am, hm })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn hand_computed_matrix() {
        // Truth: 1 1 1 2 2 7, predictions: 1 1 2 2 7 7, plus two ignored points.
        let mut c = Confusion::new();
        c.add(&[1, 1, 1, 2, 2, 7, 0, 0], &[1, 1, 2, 2, 7, 7, 3, 1]).unwrap();
        assert_eq!(c.total(), 6);
        assert_eq!(c.get(1, 1), 2);
        assert_eq!(c.get(1, 2), 1);
        assert_eq!(c.get(2, 7), 1);
        let s = c.score(ScoringRule::AllClasses);
        // car: tp 2, fn 1, fp 0 -> 2/3; bicycle: tp 1, fn 1, fp 1 -> 1/3; drivable: tp 1, fp 1 -> 1/2.
        assert!(close(s.iou[0].unwrap(), 2.0 / 3.0));
        assert!(close(s.iou[1].unwrap(), 1.0 / 3.0));
        assert!(close(s.iou[6].unwrap(), 0.5));
        // The seven empty classes score 0 and count in the mean.
        for c in [2, 3, 4, 5, 7, 8, 9] {
            assert_eq!(s.iou[c], Some(0.0));
        }
        assert!(close(s.miou, (2.0 / 3.0 + 1.0 / 3.0 + 0.5) / 10.0));
        assert!(close(s.things.unwrap(), (2.0 / 3.0 + 1.0 / 3.0) / 6.0));
        assert!(close(s.stuff.unwrap(), 0.5 / 4.0));
    }

    #[test]
    fn poss_merges_vegetation_into_terrain_and_scores_five_classes() {
        let mut c = Confusion::new();
        // Terrain truth predicted as vegetation counts as correct; car predicted as truck is a
        // miss for car, and truck itself is not scored.
        c.add(&[9, 9, 9, 1, 1, 6], &[10, 9, 8, 1, 4, 6]).unwrap();
        let s = c.score(ScoringRule::Poss);
        assert_eq!(s.iou.iter().filter(|v| v.is_some()).count(), 5);
        assert_eq!(s.iou[3], None); // truck
        assert_eq!(s.iou[9], None); // vegetation
        assert!(close(s.iou[8].unwrap(), 2.0 / 3.0)); // terrain: tp 2 (one merged), fn 1
        assert!(close(s.iou[0].unwrap(), 0.5)); // car
        assert!(close(s.iou[5].unwrap(), 1.0)); // pedestrian
        assert_eq!(s.iou[1], Some(0.0)); // bicycle: empty union
        assert!(close(s.miou, (2.0 / 3.0 + 0.5 + 1.0 + 0.0 + 0.0) / 5.0));
        // The same points under the 10-class rule: vegetation is a wrong prediction there.
        let all = c.score(ScoringRule::AllClasses);
        assert!(close(all.iou[8].unwrap(), 1.0 / 3.0));
    }

    #[test]
    fn invalid_input_is_refused_and_adds_nothing() {
        let mut c = Confusion::new();
        assert_eq!(
            c.add(&[1, 2], &[1]),
            Err(ScoreError::LengthMismatch { truth: 2, predictions: 1 })
        );
        assert_eq!(
            c.add(&[1, 11], &[1, 1]),
            Err(ScoreError::LabelOutOfRange { what: "ground-truth", label: 11, index: 1 })
        );
        assert_eq!(c.add(&[1, 1], &[1, 0]), Err(ScoreError::IgnorePredicted { index: 1 }));
        assert_eq!(c.total(), 0);
    }

    #[test]
    fn merge_equals_adding_everything_at_once_and_wire_round_trips() {
        let truth: Vec<u8> = (0..500u32).map(|i| (i * 7 % 11) as u8).collect();
        let pred: Vec<u8> = (0..500u32).map(|i| (i * 3 % 10 + 1) as u8).collect();
        let mut whole = Confusion::new();
        whole.add(&truth, &pred).unwrap();
        let mut parts = Confusion::new();
        for (t, p) in truth.chunks(37).zip(pred.chunks(37)) {
            let mut part = Confusion::new();
            part.add(t, p).unwrap();
            parts.merge(&part);
        }
        assert_eq!(parts, whole);
        assert_eq!(Confusion::from_wire(&whole.to_wire()), Ok(whole));
        let bad = protocol::ConfusionMatrix { classes: 10, counts: vec![0; 99] };
        assert_eq!(
            Confusion::from_wire(&bad),
            Err(ScoreError::BadShape { classes: 10, counts: 99 })
        );
    }

    #[test]
    fn means_by_hand() {
        let m = means(&[0.5686, 0.4228]).unwrap();
        assert!(close(m.am, 0.4957));
        assert!(close(m.hm, 2.0 * 0.5686 * 0.4228 / (0.5686 + 0.4228)));
        assert_eq!(means(&[0.3, 0.0]).unwrap().hm, 0.0);
        assert_eq!(means(&[]), None);
    }
}
