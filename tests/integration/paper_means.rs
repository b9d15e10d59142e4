//! The paper's per-domain numbers reproduce its AM/HM columns wherever the paper is consistent
//! (see `am_hm_definition` in data/paper_tables.json): K+N for most rows, all three domains for
//! Table I at 0%. Checking every row found more inconsistent rows than that note names: Table I
//! at 5% (its AM repeats its P value) and 50% (HM), TCL at 20% and DISC at 10%, 20% and 50%,
//! and, by 0.014 to 0.018 (beyond rounding), NPN at 20% and TCL at 50%; TCL at 10% does match
//! K+N. The test pins exactly that finding.

use evaluator::means;
use integration::workspace_path;
use serde_json::Value;

fn table() -> Value {
    let path = workspace_path!("data/paper_tables.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

struct Row {
    name: String,
    k: f64,
    n: f64,
    p: f64,
    am: f64,
    hm: f64,
}

fn rows() -> Vec<Row> {
    let t = table();
    let mut rows = Vec::new();
    let t1 = &t["table1_baseline_noise"];
    for i in 0..t1["noise"].as_array().unwrap().len() {
        let at = |k: &str| t1[k][i].as_f64().unwrap();
        rows.push(Row {
            name: format!("table1 dglss {}", at("noise")),
            k: at("K"),
            n: at("N"),
            p: at("P"),
            am: at("AM"),
            hm: at("HM"),
        });
    }
    for (table, name_key) in [("table2_methods", "method"), ("table4_ablation", "row")] {
        for r in t[table].as_array().unwrap() {
            let at = |k: &str| r[k].as_f64().unwrap();
            rows.push(Row {
                name: format!("{table} {} {}", r[name_key].as_str().unwrap(), at("noise")),
                k: at("K"),
                n: at("N"),
                p: at("P"),
                am: at("AM"),
                hm: at("HM"),
            });
        }
    }
    rows
}

/// Published values have two decimals and are computed from unrounded per-domain values: the
/// inputs' rounding (±0.005) plus the output's (±0.005) bound the disagreement.
fn agrees(published: f64, ours: f64) -> bool {
    (published - ours).abs() <= 0.01 + 1e-9
}

#[test]
fn paper_summary_columns_follow_the_documented_definitions() {
    let (mut kn, mut all, mut neither) = (vec![], vec![], vec![]);
    for row in rows() {
        let m_kn = means(&[row.k, row.n]).unwrap();
        let m_all = means(&[row.k, row.n, row.p]).unwrap();
        if agrees(row.am, m_kn.am) && agrees(row.hm, m_kn.hm) {
            kn.push(row.name);
        } else if agrees(row.am, m_all.am) && agrees(row.hm, m_all.hm) {
            all.push(row.name);
        } else {
            neither.push(row.name);
        }
    }
    assert_eq!(all, vec!["table1 dglss 0".to_string()], "rows matching the 3-domain means");
    assert_eq!(
        neither,
        vec![
            "table1 dglss 0.05",
            "table1 dglss 0.5",
            "table2_methods disc 0.1",
            "table2_methods tcl 0.2",
            "table2_methods disc 0.2",
            "table2_methods npn 0.2",
            "table2_methods tcl 0.5",
            "table2_methods disc 0.5",
        ],
        "rows matching neither definition"
    );
    assert_eq!(kn.len(), 6 - 3 + 12 - 6 + 8, "every other row matches K+N: {kn:?}");
}

#[test]
fn shipped_table_is_the_shared_spec() {
    // CI has ../shared beside the clone; the project ships its own copy for reports.
    let shared = workspace_path!("../shared/spec/paper_tables.json");
    let Ok(spec) = std::fs::read_to_string(&shared) else {
        eprintln!("skipping: {} not present", shared.display());
        return;
    };
    let ours = workspace_path!("data/paper_tables.json");
    assert_eq!(std::fs::read_to_string(ours).unwrap(), spec);
}
