//! Kept outside the one integration-test binary (`tests/integration`) on purpose: cargo builds a
//! package's binaries only for that package's own integration tests, so this file is what makes
//! `cargo test --workspace` build `target/<profile>/sweep`, which the integration tests run.

#[test]
fn the_sweep_binary_is_built_and_starts() {
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_sweep"))
        .arg("--help")
        .output()
        .expect("the sweep binary runs");
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
}
