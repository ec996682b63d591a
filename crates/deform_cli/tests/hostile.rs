//! Hostile files and arguments: each is refused with exit status 1 and one line on stderr naming
//! the file or option and the problem, nothing is written, the inputs are left byte for byte as
//! they were, and the process runs under a 1.5 GiB address-space limit (so an allocation over
//! 1 GiB would abort it rather than pass).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn assets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets")
}

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deform_core/tests/fixtures")
}

/// A fresh folder for one test.
fn folder(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("hostile-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `deform ARGS` under `ulimit -v` (1.5 GiB of address space).
fn deform_limited(args: &[&std::ffi::OsStr]) -> Output {
    Command::new("sh")
        .arg("-c")
        .arg("ulimit -v 1572864 && exec \"$0\" \"$@\"")
        .arg(env!("CARGO_BIN_EXE_deform"))
        .args(args)
        .output()
        .unwrap()
}

fn snapshot(files: &[&Path]) -> Vec<Option<Vec<u8>>> {
    files.iter().map(|f| std::fs::read(f).ok()).collect()
}

/// Runs `deform ARGS`; it must fail with status 1 and one stderr line containing every string
/// of `expect`, leave `inputs` unchanged and `outputs` unwritten (or as they were), and leave no
/// temporary file in `dir`.
fn refused(
    dir: &Path,
    args: &[&std::ffi::OsStr],
    inputs: &[&Path],
    outputs: &[&Path],
    expect: &[&str],
) {
    let before = snapshot(inputs);
    let out_before = snapshot(outputs);
    let o = deform_limited(args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{args:?}: {:?}\n{err}", o.status);
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "{args:?}: not one line:\n{err}"
    );
    for e in expect {
        assert!(
            err.contains(e),
            "{args:?}: `{}` should mention `{e}`",
            err.trim_end()
        );
    }
    assert_eq!(snapshot(inputs), before, "{args:?}: an input changed");
    assert_eq!(
        snapshot(outputs),
        out_before,
        "{args:?}: an output was written"
    );
    let leftovers: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(
        leftovers.is_empty(),
        "{args:?}: temporary files left: {leftovers:?}"
    );
    eprintln!("refused: {}", err.trim_end());
}

/// `deform arap --mesh MESH --constraints CONS EXTRA -o OUT` refused as [`refused`] says, with
/// the mesh and the constraints as inputs and `OUT` as the output.
fn arap_refused(
    dir: &Path,
    mesh: &Path,
    cons: &Path,
    out: &Path,
    extra: &[&std::ffi::OsStr],
    expect: &[&str],
) {
    let mut args = vec![
        os("arap"),
        os("--mesh"),
        mesh.as_os_str(),
        os("--constraints"),
        cons.as_os_str(),
    ];
    args.extend_from_slice(extra);
    args.extend([os("-o"), out.as_os_str()]);
    refused(dir, &args, &[mesh, cons], &[out], expect);
}

fn os<S: AsRef<std::ffi::OsStr> + ?Sized>(s: &S) -> &std::ffi::OsStr {
    s.as_ref()
}

#[test]
fn crafted_meshes_are_one_line_errors_naming_the_file() {
    let dir = folder("meshes");
    let cons = dir.join("c.txt");
    std::fs::write(&cons, "0 0 0 0\n").unwrap();
    let out = dir.join("out.obj");
    let grid = {
        let p: Vec<_> = (0..9u32)
            .map(|i| deform_core::glam::Vec3::new((i % 3) as f32, (i / 3) as f32, 0.0))
            .collect();
        let t = vec![
            [0, 1, 3],
            [1, 4, 3],
            [1, 2, 4],
            [2, 5, 4],
            [3, 4, 6],
            [4, 7, 6],
            [4, 5, 7],
            [5, 8, 7],
        ];
        String::from_utf8(deform_core::io::gltf::to_bytes("g.gltf".as_ref(), &p, &t, &[]).unwrap())
            .unwrap()
    };
    let doubled = grid.replace(
        "\"nodes\":[{\"mesh\":0}]",
        &format!(
            "\"nodes\":[{}{{\"mesh\":0}}]",
            (1..24)
                .map(|i| format!("{{\"children\":[{i},{i}]}},"))
                .collect::<String>()
        ),
    );
    let cases: [(&str, &[u8], &str); 4] = [
        (
            "dangling.gltf",
            br#"{"asset":{"version":"2.0"},"meshes":[{"primitives":[{"attributes":{"POSITION":7}}]}],"nodes":[{"mesh":0}],"scenes":[{"nodes":[0]}]}"#,
            "accessor 7",
        ),
        (
            "sparse.gltf",
            br#"{"asset":{"version":"2.0"},"buffers":[{"byteLength":16,"uri":"data:application/octet-stream;base64,AAAAAAAAAAAAAAAAAAAAAA=="}],"bufferViews":[{"buffer":0,"byteLength":16}],"accessors":[{"count":4000000000,"componentType":5126,"type":"VEC3","sparse":{"count":1,"indices":{"bufferView":0,"componentType":5125},"values":{"bufferView":0}}}],"meshes":[{"primitives":[{"attributes":{"POSITION":0}}]}],"nodes":[{"mesh":0}],"scenes":[{"nodes":[0]}]}"#,
            "vertices",
        ),
        ("doubled.gltf", doubled.as_bytes(), "expands"),
        ("claims.off", b"OFF\n99999999 99999999 0\n0 0 0\n", "file ends"),
    ];
    for (name, bytes, expect) in cases {
        let mesh = dir.join(name);
        std::fs::write(&mesh, bytes).unwrap();
        arap_refused(&dir, &mesh, &cons, &out, &[], &[name, expect]);
    }
}

#[test]
fn counts_over_their_maximum_are_refused() {
    let dir = folder("counts");
    let bar = fixtures().join("bar5000.obj");
    let cons = fixtures().join("bar5000.txt");
    let out = dir.join("out.obj");
    for n in ["4000000000", "18446744073709551615"] {
        arap_refused(
            &dir,
            &bar,
            &cons,
            &out,
            &[os("--iterations"), os(n)],
            &["--iterations", n, "maximum"],
        );
        refused(
            &dir,
            &[
                os("denoise"),
                os("--mesh"),
                bar.as_os_str(),
                os("--iterations"),
                os(n),
                os("-o"),
                out.as_os_str(),
            ],
            &[&bar],
            &[&out],
            &["--iterations", "maximum"],
        );
    }
    arap_refused(
        &dir,
        &bar,
        &cons,
        &out,
        &[os("--history"), os("4000000000")],
        &["--history", "maximum"],
    );
    arap_refused(
        &dir,
        &bar,
        &cons,
        &out,
        &[os("--threads"), os("4000000000")],
        &["--threads", "maximum"],
    );
    let cyl = assets().join("poses/cylinder-skinning");
    let (a, b) = (cyl.join("cylinder.obj"), cyl.join("cylinder-2.obj"));
    refused(
        &dir,
        &[
            os("interpolate"),
            os("--pose"),
            a.as_os_str(),
            os("--pose"),
            b.as_os_str(),
            os("--weights"),
            os("1e39,0"),
            os("-o"),
            out.as_os_str(),
        ],
        &[&a, &b],
        &[&out],
        &["--weights", "1e39"],
    );
    refused(
        &dir,
        &[
            os("interpolate"),
            os("--pose"),
            a.as_os_str(),
            os("--pose"),
            b.as_os_str(),
            os("--method"),
            os("dihedral"),
            os("--weights"),
            os("0.5,0.5"),
            os("--refine"),
            os("4000000000"),
            os("-o"),
            out.as_os_str(),
        ],
        &[&a, &b],
        &[&out],
        &["--refine", "maximum"],
    );
}

#[test]
fn nothing_a_user_has_is_overwritten() {
    let dir = folder("overwrite");
    let mesh = dir.join("spot.obj");
    std::fs::copy(assets().join("meshes/spot.obj"), &mesh).unwrap();
    let cons = dir.join("spot.txt");
    std::fs::copy(assets().join("constraints/spot.txt"), &cons).unwrap();
    // the output is the input, by the same path, through "./..", or through a link
    let via_dots = dir.join(".").join("spot.obj");
    let link = dir.join("link.obj");
    std::os::unix::fs::symlink(&mesh, &link).unwrap();
    for o in [&mesh, &via_dots, &link] {
        refused(
            &dir,
            &[
                os("denoise"),
                os("--mesh"),
                mesh.as_os_str(),
                os("-o"),
                o.as_os_str(),
            ],
            &[&mesh],
            &[],
            &["would overwrite the input"],
        );
    }
    // the report is the mesh output, or the constraints
    let out = dir.join("out.obj");
    arap_refused(
        &dir,
        &mesh,
        &cons,
        &out,
        &[os("--report"), out.as_os_str()],
        &["two outputs name the same file"],
    );
    arap_refused(
        &dir,
        &mesh,
        &cons,
        &out,
        &[os("--report"), cons.as_os_str()],
        &["would overwrite the input", "spot.txt"],
    );
    // --out-dir: two poses with one stem, and a pose named like the target in the target's folder
    let cyl = assets().join("poses/cylinder-skinning");
    let other = dir.join("elsewhere");
    std::fs::create_dir_all(&other).unwrap();
    let twin = other.join("cylinder-2.obj");
    std::fs::copy(cyl.join("cylinder-2.obj"), &twin).unwrap();
    let source = cyl.join("cylinder.obj");
    let target = dir.join("target.obj");
    std::fs::copy(&source, &target).unwrap();
    let poses = dir.join("poses");
    refused(
        &dir,
        &[
            os("transfer"),
            os("--source-ref"),
            source.as_os_str(),
            os("--source-pose"),
            cyl.join("cylinder-2.obj").as_os_str(),
            os("--source-pose"),
            twin.as_os_str(),
            os("--target-ref"),
            target.as_os_str(),
            os("--out-dir"),
            poses.as_os_str(),
        ],
        &[&source, &target, &twin],
        &[&poses.join("cylinder-2.obj")],
        &["two outputs name the same file"],
    );
    let named_like_target = other.join("target.obj");
    std::fs::copy(cyl.join("cylinder-3.obj"), &named_like_target).unwrap();
    refused(
        &dir,
        &[
            os("transfer"),
            os("--source-ref"),
            source.as_os_str(),
            os("--source-pose"),
            named_like_target.as_os_str(),
            os("--target-ref"),
            target.as_os_str(),
            os("--out-dir"),
            dir.as_os_str(),
        ],
        &[&source, &target, &named_like_target],
        &[],
        &["would overwrite the input", "target.obj"],
    );
    assert!(
        !poses.exists(),
        "the output folder was created for a refused run"
    );
}

fn write_obj(path: &Path, positions: &[deform_core::glam::Vec3], triangles: &[[u32; 3]]) {
    std::fs::write(path, deform_core::io::obj::to_string(positions, triangles)).unwrap();
}

#[test]
fn a_saved_correspondence_is_reused_only_for_the_meshes_and_markers_it_was_made_from() {
    let dir = folder("correspondence");
    let cyl = assets().join("poses/cylinder-skinning");
    let source = cyl.join("cylinder.obj");
    let rest = deform_core::io::read_mesh(&source).unwrap();
    // a target with the same triangles but another shape, treated as a different mesh
    let target = dir.join("target.obj");
    let broad = |s: f32| -> Vec<deform_core::glam::Vec3> {
        rest.positions()
            .iter()
            .map(|p| deform_core::glam::Vec3::new(s * p.x, p.y, s * p.z))
            .collect()
    };
    write_obj(&target, &broad(1.5), rest.triangles());
    let markers = dir.join("markers.txt");
    std::fs::write(&markers, "0 0\n105 105\n210 210\n315 315\n419 419\n").unwrap();
    let c = dir.join("c.txt");
    let out = dir.join("out.glb");
    let run = || {
        let o = deform_limited(&[
            os("transfer"),
            os("--source-ref"),
            source.as_os_str(),
            os("--source-pose"),
            cyl.join("cylinder-2.obj").as_os_str(),
            os("--target-ref"),
            target.as_os_str(),
            os("--markers"),
            markers.as_os_str(),
            os("--correspondence"),
            c.as_os_str(),
            os("-o"),
            out.as_os_str(),
        ]);
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(o.status.success(), "{err}");
        err
    };
    let first = run();
    assert!(first.contains("correspondence:"), "{first}");
    let header = std::fs::read_to_string(&c).unwrap();
    assert!(
        header.lines().next().unwrap().contains(" meshes "),
        "{header}"
    );
    // the same inputs: reused
    let second = run();
    assert!(
        second.contains("triangle pairs") && !second.contains("correspondence:"),
        "{second}"
    );
    // another target shape: computed again
    write_obj(&target, &broad(1.8), rest.triangles());
    let third = run();
    assert!(third.contains("computing it again"), "{third}");
    // other markers: computed again
    std::fs::write(&markers, "0 0\n105 105\n210 210\n315 315\n").unwrap();
    let fourth = run();
    assert!(fourth.contains("computing it again"), "{fourth}");
    // without markers, a stale file is an error rather than silently reused
    write_obj(&target, &broad(2.0), rest.triangles());
    refused(
        &dir,
        &[
            os("transfer"),
            os("--source-ref"),
            source.as_os_str(),
            os("--source-pose"),
            cyl.join("cylinder-2.obj").as_os_str(),
            os("--target-ref"),
            target.as_os_str(),
            os("--correspondence"),
            c.as_os_str(),
            os("-o"),
            dir.join("never.glb").as_os_str(),
        ],
        &[&source, &target, &c],
        &[&dir.join("never.glb")],
        &["c.txt", "give --markers"],
    );
}
