//! `iterfx smoke basis` end to end: `--json` derives the Table 3.1 template (thesis §3.4)
//! and reports its measured properties (the simulation itself: `smoke_sim_cli.rs`).

use crate::util::{assert_one_line_error, bin, run};
use serde_json::Value;

/// Table 3.1, column (2:1) (k = (1, 2)), as printed.
const TABLE_3_1_2_1: [(&str, f64); 9] = [
    ("1,1", 1.0),
    ("1,3", 0.0277351959),
    ("1,5", -0.2166411175),
    ("3,1", -0.4866818264),
    ("3,3", 0.0543786840),
    ("3,5", 0.0647091549),
    ("5,1", 0.0920090959),
    ("5,3", -0.0381742496),
    ("5,5", 0.0045027306),
];

#[test]
fn smoke_basis_json_reproduces_table_3_1() {
    let r = run(bin().args(["smoke", "basis", "--ratio", "2:1", "--json"]));
    assert_eq!(r.code, 0, "stderr: {}", r.stderr);
    assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    let v: Value = serde_json::from_str(&r.stdout).expect("stdout is JSON");
    assert_eq!(v["ratio"], "2:1");
    assert_eq!(v["k"], serde_json::json!([1, 2]));
    let w = v["weights"].as_object().expect("weights object");
    assert_eq!(w.len(), 9);
    for (key, want) in TABLE_3_1_2_1 {
        let got = w[key].as_f64().unwrap_or_else(|| panic!("weight {key}"));
        assert!(
            (got - want).abs() < 1e-9,
            "w({key}) = {got}, Table 3.1 {want}"
        );
    }
    // ‖h‖: the exact value (the table prints 1.3121697019).
    let n = v["norm_h"].as_f64().unwrap();
    assert!((n - 1.312_169_701_884_273).abs() < 1e-12, "{n}");
    // All 8 roots (the Bezout bound), 6 of them real.
    assert_eq!(v["solutions"].as_array().map(Vec::len), Some(8));
    assert_eq!(v["real_solutions"], 6);
    let t = &v["tabulated"];
    for key in [
        "max_divergence",
        "max_divergence_fd",
        "boundary_max",
        "norm",
        "overlaps_phi_half",
        "overlaps_phi_quarter",
    ] {
        assert!(!t[key].is_null(), "tabulated.{key} missing");
    }
    assert!((t["norm"].as_f64().unwrap() - 1.0).abs() < 1e-9);
    assert!(t["boundary_max"].as_f64().unwrap() < 1e-12);
    assert!(t["overlaps_phi_half"]["max_abs"].as_f64().unwrap() < 1e-9);
    assert_eq!(
        t["overlaps_phi_half"]["values"].as_array().map(Vec::len),
        Some(8)
    );
    assert_eq!(t["overlaps_phi_quarter"]["neighbours"], 48);
    assert_eq!(t["overlaps_phi_quarter"]["orthogonal"], 8);
    assert_eq!(t["overlaps_phi_quarter"]["colours"], 4);
    assert!(v.get("triplet").is_none(), "2D by default");
}

#[test]
fn smoke_basis_bad_flags_are_usage_errors() {
    let r = run(bin().args(["smoke", "basis", "--grid", "30"]));
    assert_one_line_error(&r, 2, "--grid");
    let r = run(bin().args(["smoke", "basis", "--ratio", "0:1"]));
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(!r.stderr.contains("panicked"));
}
