//! The shipped sweep files against the trainer: the validator in `spec` cannot see the trainer's
//! own checks, so they meet here.

use integration::workspace_path;
use spec::load;

/// Every run of the shipped sweeps is one the trainer accepts: the validator's combination rules
/// are at least as strict as the recipes' own.
#[test]
fn every_shipped_run_is_a_valid_training_plan_and_recipe() {
    for name in ["smoke", "noise", "methods", "ablation", "claims"] {
        let path = workspace_path!("sweeps").join(format!("{name}.yaml"));
        let sweep = load(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
        for run in sweep.runs() {
            let s = &run.spec;
            trainer::method::check_components(s.method, &s.components)
                .unwrap_or_else(|e| panic!("{name} run {}: {e}", run.index));
            let plan = trainer::train::TrainPlan::new(s)
                .unwrap_or_else(|e| panic!("{name} run {}: {e}", run.index));
            trainer::method::Recipe::new(s)
                .unwrap_or_else(|e| panic!("{name} run {}: {e}", run.index));
            assert_eq!(plan.batch.polarmix.is_some(), s.components.polarmix);
        }
    }
}
