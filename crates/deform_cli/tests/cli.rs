//! End-to-end tests of the `deform` binary.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Command;

fn deform() -> Command {
    Command::new(env!("CARGO_BIN_EXE_deform"))
}

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deform_core/tests/fixtures")
}

/// The repository's bundled, redistributable assets (licences in `assets/LICENSES.md`).
fn assets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets")
}

/// The research-only data named by `DEFORM_RESEARCH_DATA` (the tests that read it are ignored
/// unless run with `-- --ignored`).
fn research_data() -> PathBuf {
    let p = std::env::var_os("DEFORM_RESEARCH_DATA")
        .map(PathBuf::from)
        .expect("this test reads research-only meshes: set DEFORM_RESEARCH_DATA to their folder");
    assert!(
        p.is_dir(),
        "DEFORM_RESEARCH_DATA={} is not a folder",
        p.display()
    );
    p
}

fn tmp(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cli");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn obj_lines(path: &Path, prefix: &str) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| l.starts_with(prefix))
        .map(str::to_owned)
        .collect()
}

#[test]
fn arap_writes_the_mesh_in_input_order_and_a_report() {
    let out = tmp("bar.obj");
    let report = tmp("bar.json");
    let status = deform()
        .args(["arap", "--mesh"])
        .arg(fixtures().join("bar5000.obj"))
        .arg("--constraints")
        .arg(fixtures().join("bar5000.txt"))
        .args(["--iterations", "6", "--threads", "1", "-o"])
        .arg(&out)
        .arg("--report")
        .arg(&report)
        .status()
        .unwrap();
    assert!(status.success());
    assert_eq!(
        obj_lines(&out, "f "),
        obj_lines(&fixtures().join("bar5000.obj"), "f ")
    );
    assert_eq!(obj_lines(&out, "v ").len(), 5204);
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["vertex_count"], 5204);
    assert_eq!(r["triangle_count"], 10404);
    assert_eq!(r["iterations"], 6);
    assert_eq!(r["threads"], 1);
    let e: Vec<f64> = r["energies"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(e.len(), 7);
    assert!(e.windows(2).all(|w| w[1] <= w[0]));
    assert_eq!(r["per_iteration_seconds"].as_array().unwrap().len(), 6);
    assert!(r["precompute_seconds"].as_f64().unwrap() > 0.0);
    // the constrained vertices are at their targets
    let targets = std::fs::read_to_string(fixtures().join("bar5000.txt")).unwrap();
    let verts = obj_lines(&out, "v ");
    for line in targets.lines().filter(|l| !l.starts_with('#')).take(50) {
        let t: Vec<f64> = line
            .split_whitespace()
            .map(|x| x.parse().unwrap())
            .collect();
        let v: Vec<f64> = verts[t[0] as usize]
            .split_whitespace()
            .skip(1)
            .map(|x| x.parse().unwrap())
            .collect();
        for k in 0..3 {
            assert!((v[k] - t[k + 1]).abs() < 1e-5);
        }
    }
}

#[test]
fn accelerated_and_other_energies_run() {
    for extra in [
        &["--accelerate"][..],
        &["--energy", "spokes-and-rims", "--accelerator", "anderson"],
        &[
            "--energy",
            "smooth-rotations",
            "--alpha",
            "0.05",
            "--weights",
            "clamped",
        ],
    ] {
        let out = tmp("acc.obj");
        let st = deform()
            .args(["arap", "--mesh"])
            .arg(fixtures().join("bar5000_jit.obj"))
            .arg("--constraints")
            .arg(fixtures().join("bar5000_jit.txt"))
            .args(extra)
            .arg("-o")
            .arg(&out)
            .status()
            .unwrap();
        assert!(st.success(), "{extra:?}");
    }
}

#[test]
fn gltf_input_with_seams_gives_a_closed_obj() {
    let fox = assets().join("models/Fox.glb");
    let cons = tmp("fox.txt");
    std::fs::write(&cons, "0 0 0 0\n1 0 10 0\n").unwrap();
    let out = tmp("fox.obj");
    let st = deform()
        .args(["arap", "--mesh"])
        .arg(&fox)
        .arg("--constraints")
        .arg(&cons)
        .arg("-o")
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    let data = deform_core_read(&fox);
    let verts = obj_lines(&out, "v ");
    assert_eq!(verts.len(), data.len());
    // vertices that coincide in the file still coincide
    let mut seen = std::collections::HashMap::new();
    for (i, p) in data.iter().enumerate() {
        if let Some(&j) = seen.get(p) {
            assert_eq!(verts[i], verts[j], "seam copies {i} and {j} differ");
        } else {
            seen.insert(*p, i);
        }
    }
}

fn deform_core_read(path: &Path) -> Vec<[u32; 3]> {
    // bit patterns of positions, to compare exactly
    deform_core::io::read_mesh_data(path)
        .unwrap()
        .positions
        .iter()
        .map(|p| p.to_array().map(f32::to_bits))
        .collect()
}

fn fails_cleanly(args: &[&str], mesh: &Path, constraints_text: &str, expect: &str) {
    let cons = tmp(&format!("bad{}.txt", expect.len()));
    std::fs::write(&cons, constraints_text).unwrap();
    let out = tmp(&format!("never{}.obj", expect.len()));
    let _ = std::fs::remove_file(&out);
    let o = deform()
        .args(["arap", "--mesh"])
        .arg(mesh)
        .arg("--constraints")
        .arg(&cons)
        .args(args)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8(o.stderr).unwrap();
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    assert!(err.contains(expect), "{err} should mention {expect}");
    assert!(!out.exists(), "output written despite the error");
}

#[test]
fn bad_input_is_a_one_line_error_and_writes_nothing() {
    let bar = fixtures().join("bar5000.obj");
    fails_cleanly(&[], &tmp("missing.obj"), "0 0 0 0\n", "missing.obj");
    fails_cleanly(
        &[],
        &fixtures().join("README.md"),
        "0 0 0 0\n",
        "unsupported mesh format",
    );
    fails_cleanly(&[], &bar, "99999 0 0 0\n", "out of range");
    fails_cleanly(&[], &bar, "0 nan 0 0\n", "not finite");
    fails_cleanly(&[], &bar, "0 1 2\n", "line 1");
    let broken = tmp("broken.obj");
    std::fs::write(&broken, "v 0 0 0\nv 1 0 0\nf 1 2 3\n").unwrap();
    fails_cleanly(&[], &broken, "0 0 0 0\n", "line 3");
    let nan = tmp("nan.obj");
    std::fs::write(&nan, "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    fails_cleanly(&[], &nan, "0 0 0 0\n", "vertex 1");
}

/// `deform interpolate --pose A --pose B --method dihedral --animate STEPS`, to be continued.
fn dihedral_animation<'a>(a: &'a Path, b: &'a Path, steps: &'a str) -> Vec<&'a OsStr> {
    vec![
        "interpolate".as_ref(),
        "--pose".as_ref(),
        a.as_os_str(),
        "--pose".as_ref(),
        b.as_os_str(),
        "--method".as_ref(),
        "dihedral".as_ref(),
        "--animate".as_ref(),
        steps.as_ref(),
    ]
}

/// A dihedral animation from `a` to `b` in `steps` with `extra` arguments, its files named after
/// `name`: (its report, its last frame's positions).
fn play_dihedral(
    a: &Path,
    b: &Path,
    steps: &str,
    extra: &[&str],
    name: &str,
) -> (serde_json::Value, Vec<deform_core::glam::Vec3>) {
    let (out, report) = (tmp(&format!("{name}.obj")), tmp(&format!("{name}.json")));
    let mut args = dihedral_animation(a, b, steps);
    args.extend(extra.iter().map(OsStr::new));
    args.extend([OsStr::new("--report"), report.as_os_str()]);
    args.extend([OsStr::new("-o"), out.as_os_str()]);
    run_ok(&args);
    let r = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    (r, deform_core::io::read_mesh_data(&out).unwrap().positions)
}

/// `deform ARGS` fails, naming `what` on stderr.
fn run_refused(args: &[&std::ffi::OsStr], what: &str) {
    let output = deform().args(args).output().unwrap();
    assert!(!output.status.success(), "{args:?}");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains(what), "{args:?}: {stderr}");
}

fn run_ok(args: &[&std::ffi::OsStr]) {
    let output = deform().args(args).output().unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

#[test]
#[ignore = "needs DEFORM_RESEARCH_DATA"]
fn poisson_deform_runs_on_the_survey_files_and_on_arap_constraints() {
    let survey = research_data().join("meshes/deformation-survey");
    let out = tmp("survey_poisson.obj");
    run_ok(&[
        "poisson-deform".as_ref(),
        "--mesh".as_ref(),
        survey.join("bar.off").as_os_str(),
        "--constraints".as_ref(),
        survey.join("bar.sel").as_os_str(),
        "--handle-transform".as_ref(),
        survey.join("bar.def").as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    assert_eq!(obj_lines(&out, "v ").len(), 6084);

    // `deform arap`'s format: the pinned bottom stays, the listed top follows the transform
    let transform = tmp("quarter_turn.txt");
    std::fs::write(
        &transform,
        "# a quarter turn about the bar's axis\n0 -1 0 1\n1 0 0 0\n0 0 1 0\n0 0 0 1\n",
    )
    .unwrap();
    let out = tmp("bar_poisson.obj");
    run_ok(&[
        "poisson-deform".as_ref(),
        "--mesh".as_ref(),
        fixtures().join("bar5000.obj").as_os_str(),
        "--constraints".as_ref(),
        fixtures().join("bar5000.txt").as_os_str(),
        "--handle-transform".as_ref(),
        transform.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    assert_eq!(
        obj_lines(&out, "v ").len(),
        obj_lines(&fixtures().join("bar5000.obj"), "v ").len()
    );
}

#[test]
#[ignore = "needs DEFORM_RESEARCH_DATA"]
fn poisson_deform_refuses_a_singular_transform_and_writes_nothing() {
    let survey = research_data().join("meshes/deformation-survey");
    let transform = tmp("flat.txt");
    std::fs::write(&transform, "1 0 0 0\n0 0 0 0\n0 0 1 0\n0 0 0 1\n").unwrap();
    let out = tmp("never.obj");
    let output = deform()
        .arg("poisson-deform")
        .arg("--mesh")
        .arg(survey.join("bar.off"))
        .arg("--constraints")
        .arg(survey.join("bar.sel"))
        .arg("--handle-transform")
        .arg(&transform)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!output.status.success());
    let err = String::from_utf8_lossy(&output.stderr);
    assert!(err.contains("not invertible"), "{err}");
    assert!(!out.exists());
}

#[test]
fn denoise_writes_a_mesh_and_rejects_bad_parameters() {
    let out = tmp("spot_denoised.obj");
    run_ok(&[
        "denoise".as_ref(),
        "--mesh".as_ref(),
        assets().join("meshes/spot.obj").as_os_str(),
        "--iterations".as_ref(),
        "2".as_ref(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    assert_eq!(obj_lines(&out, "v ").len(), 829);
    let never = tmp("never_denoised.obj");
    let output = deform()
        .arg("denoise")
        .arg("--mesh")
        .arg(assets().join("meshes/spot.obj"))
        .args(["--sigma=-1", "-o"])
        .arg(&never)
        .output()
        .unwrap();
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("--sigma"));
    assert!(!never.exists());
}

#[test]
fn interpolate_blends_the_cylinder_poses_and_names_bad_weights() {
    let dir = assets().join("poses/cylinder-skinning");
    let out = tmp("cylinder_mid.obj");
    run_ok(&[
        "interpolate".as_ref(),
        "--pose".as_ref(),
        dir.join("cylinder.obj").as_os_str(),
        "--pose".as_ref(),
        dir.join("cylinder-2.obj").as_os_str(),
        "--weights".as_ref(),
        "0.5,0.5".as_ref(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    assert_eq!(
        obj_lines(&out, "v ").len(),
        obj_lines(&dir.join("cylinder.obj"), "v ").len()
    );
    let never = tmp("never_interpolated.obj");
    let output = deform()
        .arg("interpolate")
        .arg("--pose")
        .arg(dir.join("cylinder.obj"))
        .arg("--pose")
        .arg(dir.join("cylinder-2.obj"))
        .args(["--weights", "0.5", "-o"])
        .arg(&never)
        .output()
        .unwrap();
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("1 weights for 2 poses"));
    assert!(!never.exists());
    // a weight that is not one is named escaped and bounded, never echoed raw
    let dir = assets().join("poses/cylinder-skinning");
    let hostile = format!("0,\u{1b}[2J{}", "9".repeat(5000));
    for (flag, list) in [("--weights", hostile.clone()), ("--bake", hostile)] {
        let output = deform()
            .arg("interpolate")
            .arg("--pose")
            .arg(dir.join("cylinder.obj"))
            .arg("--pose")
            .arg(dir.join("cylinder-2.obj"))
            .args([flag, &list, "-o"])
            .arg(tmp("never_hostile.glb"))
            .output()
            .unwrap();
        assert!(!output.status.success());
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!stderr.contains('\u{1b}'), "{flag}: an escape code echoed");
        assert!(
            stderr.len() < 400,
            "{flag}: {} bytes: {stderr}",
            stderr.len()
        );
        assert!(stderr.contains(flag), "{stderr}");
    }
}

#[test]
fn interpolate_with_the_dihedral_method_reproduces_a_selected_pose() {
    let dir = assets().join("poses/cylinder-skinning");
    let out = tmp("cylinder_dihedral.obj");
    run_ok(&[
        "interpolate".as_ref(),
        "--pose".as_ref(),
        dir.join("cylinder.obj").as_os_str(),
        "--pose".as_ref(),
        dir.join("cylinder-2.obj").as_os_str(),
        "--weights".as_ref(),
        "0,1".as_ref(),
        "--method".as_ref(),
        "dihedral".as_ref(),
        "--refine".as_ref(),
        "2".as_ref(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    let coords = |p: &std::path::Path| -> Vec<f64> {
        obj_lines(p, "v ")
            .iter()
            .flat_map(|l| {
                l.split_whitespace()
                    .skip(1)
                    .map(|x| x.parse::<f64>().unwrap())
                    .collect::<Vec<_>>()
            })
            .collect()
    };
    let (got, pose) = (coords(&out), coords(&dir.join("cylinder-2.obj")));
    assert_eq!(got.len(), pose.len());
    let worst = got
        .iter()
        .zip(&pose)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    // relative to the bounding box's diagonal (the frame solve stops at its tolerance)
    let axis = |k: usize| {
        let v = pose.iter().skip(k).step_by(3);
        v.clone().fold(f64::NEG_INFINITY, |a, &b| a.max(b))
            - v.fold(f64::INFINITY, |a, &b| a.min(b))
    };
    let diagonal = (axis(0).powi(2) + axis(1).powi(2) + axis(2).powi(2)).sqrt();
    assert!(worst < 1e-4 * diagonal, "{worst} of {diagonal}");
}

#[test]
#[ignore = "needs DEFORM_RESEARCH_DATA"]
fn transfer_writes_a_glb_with_one_morph_target_per_pose_or_objs() {
    let dir = research_data().join("poses/horse-camel");
    let glb = tmp("horse_poses.glb");
    run_ok(&[
        "transfer".as_ref(),
        "--source-ref".as_ref(),
        dir.join("horse-reference.obj").as_os_str(),
        "--source-pose".as_ref(),
        dir.join("horse-01.obj").as_os_str(),
        "--source-pose".as_ref(),
        dir.join("horse-02.obj").as_os_str(),
        "--target-ref".as_ref(),
        dir.join("horse-reference.obj").as_os_str(),
        "-o".as_ref(),
        glb.as_os_str(),
    ]);
    let (doc, _, _) = gltf::import(&glb).unwrap();
    let mesh = doc.meshes().next().unwrap();
    assert_eq!(mesh.primitives().next().unwrap().morph_targets().count(), 2);
    let out_dir = tmp("horse_objs");
    run_ok(&[
        "transfer".as_ref(),
        "--source-ref".as_ref(),
        dir.join("horse-reference.obj").as_os_str(),
        "--source-pose".as_ref(),
        dir.join("horse-03.obj").as_os_str(),
        "--target-ref".as_ref(),
        dir.join("horse-reference.obj").as_os_str(),
        "--out-dir".as_ref(),
        out_dir.as_os_str(),
    ]);
    assert!(out_dir.join("horse-03.obj").exists());
    // a target with other connectivity is refused, and nothing is written
    let never = tmp("never_camel.glb");
    let output = deform()
        .arg("transfer")
        .arg("--source-ref")
        .arg(dir.join("horse-reference.obj"))
        .arg("--source-pose")
        .arg(dir.join("horse-01.obj"))
        .arg("--target-ref")
        .arg(dir.join("camel-reference.obj"))
        .arg("-o")
        .arg(&never)
        .output()
        .unwrap();
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("connectivity"));
    assert!(!never.exists());
}

#[test]
#[ignore = "needs DEFORM_RESEARCH_DATA"]
fn transfer_onto_a_different_mesh_through_markers_saves_and_reuses_the_correspondence() {
    let dir = research_data().join("poses/horse-camel");
    let corr = tmp("horse_camel.corr");
    let _ = std::fs::remove_file(&corr);
    let args = |out: &std::path::Path, markers: Option<&std::path::Path>| {
        let mut c = deform();
        c.arg("transfer")
            .arg("--source-ref")
            .arg(dir.join("horse-reference.obj"))
            .arg("--source-pose")
            .arg(dir.join("horse-03.obj"))
            .arg("--target-ref")
            .arg(dir.join("camel-reference.obj"))
            .arg("--correspondence")
            .arg(&corr)
            .arg("-o")
            .arg(out);
        if let Some(m) = markers {
            c.arg("--markers").arg(m);
        }
        c.output().unwrap()
    };
    let glb = tmp("camel_poses.glb");
    let first = args(&glb, Some(&dir.join("horse_camel.cons")));
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let log = String::from_utf8_lossy(&first.stderr);
    assert!(log.contains("triangle pairs from 107 markers"), "{log}");
    assert!(log.contains("are inverted"), "{log}");
    assert!(corr.exists());
    let (doc, _, _) = gltf::import(&glb).unwrap();
    let prim = doc.meshes().next().unwrap().primitives().next().unwrap();
    assert_eq!(prim.morph_targets().count(), 1);
    // the second run reads the saved correspondence and needs no markers
    let glb2 = tmp("camel_poses_again.glb");
    let second = args(&glb2, None);
    assert!(
        second.status.success(),
        "{}",
        String::from_utf8_lossy(&second.stderr)
    );
    assert!(String::from_utf8_lossy(&second.stderr).contains("triangle pairs"));
    assert_eq!(std::fs::read(&glb).unwrap(), std::fs::read(&glb2).unwrap());
    // a marker out of range: a clear error, nothing written
    let _ = std::fs::remove_file(&corr);
    let bad = tmp("bad_markers.txt");
    std::fs::write(&bad, "0 0\n5 999999\n").unwrap();
    let never = tmp("never_camel_markers.glb");
    let out = args(&never, Some(&bad));
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("marker 1: target vertex 999999 is out of range"),
        "{err}"
    );
    assert!(!never.exists() && !corr.exists());
}

#[test]
fn interpolate_bakes_blends_into_morph_targets() {
    let dir = assets().join("poses/cylinder-skinning");
    let glb = tmp("cylinder_baked.glb");
    run_ok(&[
        "interpolate".as_ref(),
        "--pose".as_ref(),
        dir.join("cylinder.obj").as_os_str(),
        "--pose".as_ref(),
        dir.join("cylinder-2.obj").as_os_str(),
        "--bake".as_ref(),
        "0,0.25;0,0.5;0,0.75;0,1".as_ref(),
        "-o".as_ref(),
        glb.as_os_str(),
    ]);
    let (doc, _, _) = gltf::import(&glb).unwrap();
    let prim = doc.meshes().next().unwrap().primitives().next().unwrap();
    assert_eq!(prim.morph_targets().count(), 4);
    // baking needs a glTF output
    let output = deform()
        .arg("interpolate")
        .arg("--pose")
        .arg(dir.join("cylinder.obj"))
        .arg("--pose")
        .arg(dir.join("cylinder-2.obj"))
        .args(["--bake", "0,1", "-o"])
        .arg(tmp("never_baked.obj"))
        .output()
        .unwrap();
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains(".glb"));
}

#[test]
fn interpolate_animate_plays_the_frames_and_reports_each() {
    let dir = assets().join("poses/cylinder-skinning");
    let (a, b) = (dir.join("cylinder.obj"), dir.join("cylinder-2.obj"));
    let frames = tmp("animate_frames");
    let report = tmp("animate_report.json");
    let mut args = dihedral_animation(&a, &b, "4");
    args.extend([OsStr::new("--out-dir"), frames.as_os_str()]);
    args.extend([OsStr::new("--report"), report.as_os_str()]);
    run_ok(&args);
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let per_frame = r["frames"].as_array().unwrap();
    assert_eq!(per_frame.len(), 5);
    for (f, frame) in per_frame.iter().enumerate() {
        assert_eq!(frame["t"].as_f64().unwrap(), f as f64 / 4.0);
        assert!(frame["milliseconds"].as_f64().unwrap() > 0.0);
        assert!(frame["iterations"].as_u64().is_some());
        assert!(
            frames.join(format!("frame_{f:04}.obj")).exists(),
            "frame {f}"
        );
    }
    // the ends are the poses themselves: no edge-length error; between them, some
    let error = |f: usize| per_frame[f]["edge_length_error"].as_f64().unwrap();
    assert!(
        error(0) < 1e-6 && error(4) < 1e-6,
        "{} {}",
        error(0),
        error(4)
    );
    assert!(error(2) > 1e-4, "{}", error(2));
    let last = deform_core::io::read_mesh_data(frames.join("frame_0004.obj")).unwrap();
    let pose = deform_core::io::read_mesh_data(&b).unwrap();
    let d = last
        .positions
        .iter()
        .zip(&pose.positions)
        .map(|(x, y)| x.distance(*y))
        .fold(0.0, f32::max);
    assert!(d < 1e-3, "the last frame is {d} from the second pose");
    // no step, or a report without an animation, is refused before anything is written
    let never = tmp("never_animated.obj");
    for extra in [
        &["--animate", "0"][..],
        &["--weights", "0,1", "--report", "r.json"],
    ] {
        let output = deform()
            .arg("interpolate")
            .arg("--pose")
            .arg(&a)
            .arg("--pose")
            .arg(&b)
            .args(extra)
            .arg("-o")
            .arg(&never)
            .output()
            .unwrap();
        assert!(!output.status.success(), "{extra:?}");
        assert!(!never.exists());
    }
}

#[test]
fn interpolate_animate_plays_the_reduced_model_as_the_dihedral_blend() {
    let dir = assets().join("poses/cylinder-skinning");
    let (a, b) = (dir.join("cylinder.obj"), dir.join("cylinder-2.obj"));
    let (dihedral, _) = play_dihedral(&a, &b, "8", &[], "animate_dihedral_8");
    let (out, report) = (tmp("animate_reduced.obj"), tmp("animate_reduced.json"));
    let mut args = dihedral_animation(&a, &b, "8");
    args[6] = OsStr::new("reduced");
    args.extend([OsStr::new("--report"), report.as_os_str()]);
    args.extend([OsStr::new("-o"), out.as_os_str()]);
    run_ok(&args);
    let reduced: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(reduced["method"], "reduced");
    let frames = reduced["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 9);
    // without refinement no iterations, every frame final
    assert!(
        frames
            .iter()
            .all(|f| f["iterations"] == 0 && f["converged"] == true),
        "{reduced}"
    );
    // as close to the blended lengths as the dihedral blend, and the last frame the pose itself
    let error = |r: &serde_json::Value| r["mean_edge_length_error"].as_f64().unwrap();
    assert!(
        error(&reduced) <= 1.1 * error(&dihedral),
        "{} vs {}",
        error(&reduced),
        error(&dihedral)
    );
    let last = deform_core::io::read_mesh_data(&out).unwrap().positions;
    let pose = deform_core::io::read_mesh_data(&b).unwrap().positions;
    let off = last
        .iter()
        .zip(&pose)
        .map(|(x, y)| x.distance(*y))
        .fold(0.0, f32::max);
    assert!(off < 1e-4, "the last frame is {off} from the pose");
}

#[test]
fn interpolate_animate_holds_the_frame_solve_to_a_time_budget() {
    let dir = assets().join("poses/cylinder-skinning");
    // a jump-like animation (two steps over a large bend), so that frames need several iterations
    let (a, b) = (dir.join("cylinder.obj"), dir.join("cylinder-4.obj"));
    let (free, free_last) = play_dihedral(&a, &b, "2", &[], "animate_budget_none");
    let (held, held_last) =
        play_dihedral(&a, &b, "2", &["--time-budget-ms", "0"], "animate_budget_0");
    assert_eq!(held["frame_time_budget_ms"], 0.0);
    assert!(free["frame_time_budget_ms"].is_null());
    let iterations = |r: &serde_json::Value| -> Vec<u64> {
        r["frames"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f["iterations"].as_u64().unwrap())
            .collect()
    };
    // no time: one iteration a frame where the free solve takes more
    assert!(iterations(&held).iter().all(|&i| i <= 1), "{held}");
    assert!(iterations(&free).iter().any(|&i| i > 1), "{free}");
    // a frame stopped short past its bound is held (the previous shape stays), and counted
    let shown = |r: &serde_json::Value| -> Vec<String> {
        r["frames"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f["shown"].as_str().unwrap().to_owned())
            .collect()
    };
    let held_count = |r: &serde_json::Value| shown(r).iter().filter(|s| *s == "held").count();
    assert!(held_count(&held) >= 1, "{held}");
    assert!(held_count(&held) >= held_count(&free), "{held} {free}");
    assert_eq!(held["held_frames"], held_count(&held));
    assert!(held["max_edge_length_error"].as_f64().unwrap() > 0.0);
    // a held last frame settles after the animation, as a game's next frames settle it: `-o`
    // holds the second pose
    assert!(held["settling_blends"].as_u64().unwrap() > 0, "{held}");
    let pose = deform_core::io::read_mesh_data(&b).unwrap().positions;
    for (r, last) in [(&free, &free_last), (&held, &held_last)] {
        let off = last
            .iter()
            .zip(&pose)
            .map(|(x, y)| x.distance(*y))
            .fold(0.0, f32::max);
        assert!(off < 1e-2, "the last frame is {off} from the pose: {r}");
    }
    // a budget that is not a number of milliseconds is refused before anything is written
    for bad in ["-1", "NaN", "1e9"] {
        let never = tmp("never_budgeted.obj");
        let mut args = dihedral_animation(&a, &b, "2");
        args.extend([OsStr::new("--time-budget-ms"), OsStr::new(bad)]);
        args.extend([OsStr::new("-o"), never.as_os_str()]);
        run_refused(&args, "--time-budget-ms");
        assert!(!never.exists());
    }
}

/// A bar twisted a full turn, written for the command line: (the rest shape's file, the
/// twisted one's).
fn full_turn(name: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let bar = deform_core::shapes::box_bar(4, 4);
    let axis = deform_core::glam::Vec3::new(0.5, 0.5, 0.0);
    let twisted: Vec<_> = bar
        .positions()
        .iter()
        .map(|p| {
            let q = deform_core::glam::Quat::from_rotation_z(std::f32::consts::TAU * p.z / 4.0);
            axis + q * (*p - axis)
        })
        .collect();
    let (a, b) = (
        tmp(&format!("{name}_rest.obj")),
        tmp(&format!("{name}_turn.obj")),
    );
    deform_core::io::write_mesh(&a, bar.positions(), bar.triangles()).unwrap();
    deform_core::io::write_mesh(&b, &twisted, bar.triangles()).unwrap();
    (a, b)
}

#[test]
fn a_poisson_blend_that_collapses_a_full_turn_is_left_to_the_dihedral_blend() {
    let (a, b) = full_turn("poisson_turn");
    let (out, report) = (tmp("poisson_turn.obj"), tmp("poisson_turn.json"));
    let mut args = dihedral_animation(&a, &b, "4");
    args[6] = OsStr::new("poisson");
    args.extend([OsStr::new("--report"), report.as_os_str()]);
    args.extend([OsStr::new("-o"), out.as_os_str()]);
    let output = deform().args(&args).output().unwrap();
    assert!(output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("Poisson blend refused"), "{stderr}");
    assert_eq!(
        stderr.matches("Poisson blend refused").count(),
        1,
        "{stderr}"
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let frames = r["frames"].as_array().unwrap();
    // the midpoint of a full turn is where Poisson collapses: the dihedral blend shows it,
    // within the guard
    assert_eq!(frames[2]["shown"], "dihedral", "{r}");
    assert!(r["poisson_refused_frames"].as_u64().unwrap() >= 1);
    for f in frames {
        assert!(f["edge_length_error"].as_f64().unwrap() <= 0.1, "{f}");
    }
    // a one-off blend: the same, with a warning, and the file written
    let mid = tmp("poisson_turn_mid.obj");
    let output = deform()
        .args(["interpolate", "--method", "poisson", "--weights", "0,0.5"])
        .arg("--pose")
        .arg(&a)
        .arg("--pose")
        .arg(&b)
        .arg("-o")
        .arg(&mid)
        .output()
        .unwrap();
    assert!(output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("dihedral method"));
    assert!(mid.exists());
}

#[test]
fn interpolate_animate_on_two_threads_plays_the_same_frames() {
    let dir = assets().join("poses/cylinder-skinning");
    let (a, b) = (dir.join("cylinder.obj"), dir.join("cylinder-2.obj"));
    let play = |threads: &str| {
        let name = format!("animate_threads_{threads}");
        play_dihedral(&a, &b, "6", &["--threads", threads], &name)
    };
    let (one, last_one) = play("1");
    let (two, last_two) = play("2");
    assert_eq!(one["frame_solve_threads"], 1);
    assert_eq!(two["frame_solve_threads"], 2);
    // the split solve is the same arithmetic, column by column
    assert_eq!(last_one, last_two);
    for (f, g) in one["frames"]
        .as_array()
        .unwrap()
        .iter()
        .zip(two["frames"].as_array().unwrap())
    {
        assert_eq!(f["iterations"], g["iterations"]);
    }
    // a thread count past the limit is refused
    let never = tmp("never_threaded.obj");
    let mut args = dihedral_animation(&a, &b, "2");
    args.extend([OsStr::new("--threads"), OsStr::new("5000")]);
    args.extend([OsStr::new("-o"), never.as_os_str()]);
    run_refused(&args, "--threads");
}

#[test]
fn arap_reports_the_threads_an_automatic_count_resolved_to() {
    let report = tmp("bar_auto_threads.json");
    let status = deform()
        .args(["arap", "--mesh"])
        .arg(fixtures().join("bar5000.obj"))
        .arg("--constraints")
        .arg(fixtures().join("bar5000.txt"))
        .args(["--iterations", "1", "--threads", "0", "-o"])
        .arg(tmp("bar_auto_threads.obj"))
        .arg("--report")
        .arg(&report)
        .status()
        .unwrap();
    assert!(status.success());
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let threads = r["threads"].as_u64().unwrap();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as u64;
    assert!(threads >= 1, "{threads}");
    if cores == 1 {
        // one core the process may use: single-threaded, not a pool fighting over it
        assert_eq!(threads, 1);
    }
}

/// A reduced model saved by one run and loaded by the next blends the same shape; the cylinder
/// pair at 0.95 and 0.98 stays within the poses' range; a truncated model file is a one-line
/// error that leaves the output as it was; the report holds the certificate.
#[test]
fn a_saved_reduced_model_loads_and_a_damaged_one_is_refused() {
    let dir = assets().join("poses/cylinder-skinning");
    let (a, b) = (dir.join("cylinder.obj"), dir.join("cylinder-1.obj"));
    let (model, built, loaded, report) = (
        tmp("reduced.model"),
        tmp("reduced_built.obj"),
        tmp("reduced_loaded.obj"),
        tmp("reduced_report.json"),
    );
    let run = |weights: &str, extra: &[&OsStr], out: &Path| {
        let o = deform()
            .args([
                OsStr::new("interpolate"),
                OsStr::new("--pose"),
                a.as_os_str(),
            ])
            .args([OsStr::new("--pose"), b.as_os_str(), OsStr::new("--method")])
            .args([OsStr::new("reduced"), OsStr::new(weights), OsStr::new("-o")])
            .arg(out)
            .args(extra)
            .output()
            .unwrap();
        (
            o.status.success(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    for w in ["--weights=0.05,0.95", "--weights=0.02,0.98"] {
        let (ok, err) = run(w, &[OsStr::new("--save-model"), model.as_os_str()], &built);
        assert!(ok, "{err}");
        let (ok, err) = run(w, &[OsStr::new("--load-model"), model.as_os_str()], &loaded);
        assert!(ok, "{err}");
        assert_eq!(
            std::fs::read(&built).unwrap(),
            std::fs::read(&loaded).unwrap()
        );
        // both poses lie within [-2, 2]
        let mesh = deform_core::io::read_mesh(&loaded).unwrap();
        let (lo, hi) = mesh.bounding_box();
        assert!(
            lo.min_element() > -2.5 && hi.max_element() < 2.5,
            "{w}: {lo} {hi}"
        );
    }
    let bytes = std::fs::read(&model).unwrap();
    std::fs::write(&model, &bytes[..bytes.len() / 2]).unwrap();
    let before = std::fs::read(&loaded).unwrap();
    let (ok, err) = run(
        "--weights=0.5,0.5",
        &[OsStr::new("--load-model"), model.as_os_str()],
        &loaded,
    );
    assert!(
        !ok && err.contains("truncated") && err.lines().count() == 1,
        "{err}"
    );
    assert_eq!(std::fs::read(&loaded).unwrap(), before);
    let o = deform()
        .args([
            OsStr::new("interpolate"),
            OsStr::new("--pose"),
            a.as_os_str(),
        ])
        .args([OsStr::new("--pose"), b.as_os_str(), OsStr::new("--method")])
        .args(["reduced", "--animate", "40", "--report"])
        .arg(&report)
        .arg("-o")
        .arg(&loaded)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    let distance = json["certificate"]["max_distance"].as_f64().unwrap();
    assert!(distance <= 0.01, "{json}");
    assert_eq!(json["frames"].as_array().unwrap().len(), 41);
}

/// The first frame has no shape before it to hold: a first frame whose frame solve starts far
/// from its answer (the other pose as the reference) is blended again until it is shown, and no
/// frame file is ever a mesh at the origin.
#[test]
fn the_first_frame_of_an_animation_is_never_held() {
    let dir = assets().join("poses/cylinder-skinning");
    let (a, b) = (dir.join("cylinder.obj"), dir.join("cylinder-4.obj"));
    let frames = tmp("first_frame_frames");
    let (out, report) = (tmp("first_frame.obj"), tmp("first_frame.json"));
    let mut args = dihedral_animation(&a, &b, "5");
    args.extend(["--reference", "1", "--time-budget-ms", "0"].map(OsStr::new));
    args.extend([OsStr::new("--out-dir"), frames.as_os_str()]);
    args.extend([OsStr::new("--report"), report.as_os_str()]);
    args.extend([OsStr::new("-o"), out.as_os_str()]);
    run_ok(&args);
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_ne!(r["frames"][0]["shown"], "held", "{r}");
    assert!(r["settling_blends"].as_u64().unwrap() > 0, "{r}");
    for f in 0..=5 {
        let mesh =
            deform_core::io::read_mesh_data(frames.join(format!("frame_{f:04}.obj"))).unwrap();
        let spread = mesh
            .positions
            .iter()
            .map(|p| p.length())
            .fold(0.0f32, f32::max);
        assert!(spread > 0.1, "frame {f} is a mesh at the origin");
    }
    let first = deform_core::io::read_mesh_data(frames.join("frame_0000.obj")).unwrap();
    let pose = deform_core::io::read_mesh_data(&a).unwrap();
    let off = first
        .positions
        .iter()
        .zip(&pose.positions)
        .map(|(x, y)| x.distance(*y))
        .fold(0.0, f32::max);
    assert!(off < 1e-2, "the first frame is {off} from the first pose");
}
