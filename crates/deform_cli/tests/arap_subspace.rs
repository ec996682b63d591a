//! End-to-end tests of `deform arap --subspace M [--clusters C]`: the report's fields and the
//! certificate, met on Spot and missed, with a warning, on the bar; bad sizes refused.

use std::path::{Path, PathBuf};
use std::process::Command;

fn deform() -> Command {
    Command::new(env!("CARGO_BIN_EXE_deform"))
}

fn assets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets")
}

fn tmp(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cli-subspace");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Runs the subspace solve of `shape` (`spot` or `bar`); returns its stderr and report.
fn run(shape: &str, m: &str, clusters: &str) -> (String, serde_json::Value) {
    let (out, report) = (tmp(&format!("{shape}.obj")), tmp(&format!("{shape}.json")));
    let output = deform()
        .args(["arap", "--mesh"])
        .arg(assets().join(format!("meshes/{shape}.obj")))
        .arg("--constraints")
        .arg(assets().join(format!("constraints/{shape}.txt")))
        .args(["--subspace", m, "--clusters", clusters])
        .args([
            "--iterations",
            "500",
            "--tolerance",
            "1e-9",
            "--weights",
            "clamped",
            "-o",
        ])
        .arg(&out)
        .arg("--report")
        .arg(&report)
        .output()
        .unwrap();
    assert!(output.status.success(), "{output:?}");
    let r = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    (String::from_utf8(output.stderr).unwrap(), r)
}

#[test]
fn spot_meets_the_bounds_and_its_report_says_so() {
    let (stderr, r) = run("spot", "40", "150");
    assert_eq!(r["method"], "subspace");
    assert_eq!(r["functions"], 40);
    assert_eq!(r["clusters"], 150);
    assert!(r["precompute_seconds"].as_f64().unwrap() > 0.0);
    let iterations = r["iterations"].as_u64().unwrap() as usize;
    assert_eq!(
        r["per_iteration_seconds"].as_array().unwrap().len(),
        iterations
    );
    let e: Vec<f64> = r["energies"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(e.len(), iterations + 1);
    // never rising past the round-off of single-precision positions
    assert!(e.windows(2).all(|w| w[1] <= w[0] * (1.0 + 1e-7)), "{e:?}");
    let c = &r["certificate"];
    assert_eq!(c["compared"], true);
    assert_eq!(c["within_bounds"], true, "{c}");
    assert!(c["max_distance"].as_f64().unwrap() <= 0.02);
    assert!(c["energy_ratio"].as_f64().unwrap() <= 1.5);
    assert!(c["warnings"].as_array().unwrap().is_empty());
    assert!(!stderr.contains("warning"), "{stderr}");
}

#[test]
fn the_bar_misses_the_bounds_and_says_so() {
    let (stderr, r) = run("bar", "24", "100");
    let c = &r["certificate"];
    assert_eq!(c["within_bounds"], false, "{c}");
    assert!(c["max_distance"].as_f64().unwrap() > 0.02);
    assert_eq!(c["warnings"].as_array().unwrap().len(), 2);
    assert!(
        stderr.contains("warning: the subspace shape is"),
        "{stderr}"
    );
}

#[test]
fn bad_sizes_are_refused_with_their_name() {
    for (m, clusters, says) in [
        ("0", "10", "0 weight functions"),
        ("257", "10", "257 weight functions"),
        ("10", "0", "0 rotation clusters"),
        ("10", "5000", "5000 rotation clusters"),
    ] {
        let output = deform()
            .args(["arap", "--mesh"])
            .arg(assets().join("meshes/spot.obj"))
            .arg("--constraints")
            .arg(assets().join("constraints/spot.txt"))
            .args(["--subspace", m, "--clusters", clusters, "-o"])
            .arg(tmp("refused.obj"))
            .output()
            .unwrap();
        assert!(!output.status.success());
        let stderr = String::from_utf8(output.stderr).unwrap();
        assert!(stderr.contains(says), "{m} {clusters}: {stderr}");
        assert!(!tmp("refused.obj").exists());
    }
}
