//! Hostile files and arguments: each is refused with exit status 1 and one line on stderr (of at
//! most 300 characters, without control characters) naming the file or option and the problem,
//! or handled with exit status 0 and a correct output; nothing is written on failure, the inputs
//! are left byte for byte as they were, and the process runs under a 1.5 GiB address-space limit
//! (so an allocation over 1 GiB would abort it rather than pass) and a one-minute watchdog.
//! `DEFORM_BIN` runs them against another build of `deform` (to see a test fail on an older one).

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

/// The `deform` binary under test: this build's, or the one `DEFORM_BIN` names (to check that a
/// test fails on an older build).
fn deform_bin() -> std::ffi::OsString {
    std::env::var_os("DEFORM_BIN").unwrap_or_else(|| env!("CARGO_BIN_EXE_deform").into())
}

/// `deform ARGS` under `ulimit -v` (1.5 GiB of address space) and a watchdog that ends it after
/// a minute (exit status 124: a hang, or work out of all proportion to the input).
fn deform_limited(args: &[&std::ffi::OsStr]) -> Output {
    deform_with_limits("ulimit -v 1572864", args)
}

/// `deform ARGS` with the shell's `limits` (e.g. `ulimit -f 1`) and the one-minute watchdog.
fn deform_with_limits(limits: &str, args: &[&std::ffi::OsStr]) -> Output {
    Command::new("sh")
        .arg("-c")
        .arg(format!("{limits} && exec timeout 60 \"$0\" \"$@\""))
        .arg(deform_bin())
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
    assert!(
        err.trim_end().chars().count() <= 300,
        "{args:?}: a line of {} characters",
        err.trim_end().chars().count()
    );
    assert!(
        !err.trim_end().chars().any(|c| c.is_control()),
        "{args:?}: control characters reach the terminal: {err:?}"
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

/// `out` as the one line a failed run printed, or `None` for a run that succeeded; any other end
/// (a signal, a panic's exit 101, the watchdog's 124) fails the test.
fn outcome(what: &str, o: &Output) -> Option<String> {
    let err = String::from_utf8_lossy(&o.stderr).trim_end().to_owned();
    match o.status.code() {
        Some(0) => None,
        Some(1) => {
            assert_eq!(err.lines().count(), 1, "{what}: not one line:\n{err}");
            assert!(err.chars().count() <= 300, "{what}: {err}");
            Some(err)
        }
        _ => panic!("{what}: {:?}\n{err}", o.status),
    }
}

/// `transfer` of a bundled cylinder pose onto the cylinder itself (same connectivity) into
/// `out`: the arguments, and the source and pose files.
fn cylinder_transfer(out: &Path) -> (Vec<std::ffi::OsString>, (PathBuf, PathBuf)) {
    let cyl = assets().join("poses/cylinder-skinning");
    let (source, pose) = (cyl.join("cylinder.obj"), cyl.join("cylinder-2.obj"));
    let args = [
        "transfer".as_ref(),
        "--source-ref".as_ref(),
        source.as_os_str(),
        "--source-pose".as_ref(),
        pose.as_os_str(),
        "--target-ref".as_ref(),
        source.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ]
    .map(std::ffi::OsStr::to_os_string)
    .to_vec();
    (args, (source, pose))
}

/// No temporary file left in `dir`.
fn no_temporaries(dir: &Path) {
    let left: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(left.is_empty(), "temporary files left: {left:?}");
}

fn v3(x: f32, y: f32, z: f32) -> deform_core::glam::Vec3 {
    deform_core::glam::Vec3::new(x, y, z)
}

// issue 34, item 1
#[test]
fn a_thread_pool_the_system_will_not_start_is_an_error_not_a_panic() {
    let dir = folder("threads");
    let bar = fixtures().join("bar5000.obj");
    let cons = fixtures().join("bar5000.txt");
    let out = dir.join("out.obj");
    for threads in ["256", "1024"] {
        let o = deform_with_limits(
            "ulimit -v 1572864",
            &[
                os("arap"),
                os("--mesh"),
                bar.as_os_str(),
                os("--constraints"),
                cons.as_os_str(),
                os("--iterations"),
                os("2"),
                os("--threads"),
                os(threads),
                os("-o"),
                out.as_os_str(),
            ],
        );
        match outcome(threads, &o) {
            None => assert!(out.exists()),
            Some(err) => {
                assert!(err.contains("--threads"), "{err}");
                assert!(!out.exists());
            }
        }
        let _ = std::fs::remove_file(&out);
    }
}

/// A cone: one apex shared by `n` triangles around a ring (closed by a fan at the base's
/// centre).
fn cone(n: u32) -> (Vec<deform_core::glam::Vec3>, Vec<[u32; 3]>) {
    let mut p = vec![v3(0.0, 1.0, 0.0), v3(0.0, 0.0, 0.0)];
    for k in 0..n {
        let a = k as f32 / n as f32 * std::f32::consts::TAU;
        p.push(v3(a.cos(), 0.0, a.sin()));
    }
    let mut t = Vec::new();
    for k in 0..n {
        let (a, b) = (2 + k, 2 + (k + 1) % n);
        t.push([0, b, a]);
        t.push([1, a, b]);
    }
    (p, t)
}

// issue 34, item 4 (a wide fan)
#[test]
fn denoise_on_a_cone_of_thirty_thousand_triangles_is_bounded() {
    let dir = folder("cone");
    let mesh = dir.join("cone.obj");
    let (p, t) = cone(15_000);
    write_obj(&mesh, &p, &t);
    let out = dir.join("out.obj");
    let o = deform_limited(&[
        os("denoise"),
        os("--mesh"),
        mesh.as_os_str(),
        os("-o"),
        out.as_os_str(),
    ]);
    match outcome("denoise on a cone", &o) {
        None => assert!(out.exists()),
        Some(err) => {
            assert!(err.contains("shared by"), "{err}");
            assert!(!out.exists());
        }
    }
    no_temporaries(&dir);
}

// issue 34, item 4 (an edge many triangles share)
#[test]
fn interpolating_a_mesh_with_one_edge_in_thirty_thousand_triangles_is_bounded() {
    let dir = folder("book");
    let n = 30_000u32;
    // the pages of a book: triangles 0-1-k for every k
    let mut p = vec![v3(0.0, 0.0, 0.0), v3(0.0, 0.0, 1.0)];
    for k in 0..n {
        let a = k as f32 / n as f32 * std::f32::consts::PI;
        p.push(v3(a.cos(), a.sin(), 0.5));
    }
    let t: Vec<[u32; 3]> = (0..n).map(|k| [0, 1, 2 + k]).collect();
    let (a, b) = (dir.join("a.obj"), dir.join("b.obj"));
    write_obj(&a, &p, &t);
    let moved: Vec<_> = p.iter().map(|v| *v * 2.0).collect();
    write_obj(&b, &moved, &t);
    let out = dir.join("out.obj");
    let o = deform_limited(&[
        os("interpolate"),
        os("--pose"),
        a.as_os_str(),
        os("--pose"),
        b.as_os_str(),
        os("--method"),
        os("linear"),
        os("--weights"),
        os("0.5,0.5"),
        os("-o"),
        out.as_os_str(),
    ]);
    match outcome("interpolate a book", &o) {
        None => {
            let d = deform_core::io::read_mesh_data(&out).unwrap();
            for (x, (p, q)) in d.positions.iter().zip(p.iter().zip(&moved)) {
                assert!(x.distance((*p + *q) * 0.5) < 1e-5, "{x} {p} {q}");
            }
        }
        Some(err) => assert!(!out.exists(), "{err}"),
    }
}

// issue 34, item 5
#[test]
fn an_animation_of_a_hundred_thousand_frames_is_checked_in_proportion() {
    let dir = folder("animate-many");
    let cyl = assets().join("poses/cylinder-skinning");
    // poses that do not share their triangles: refused once read, after the frame paths are
    // checked, so the run measures the check
    let a = cyl.join("cylinder.obj");
    let b = dir.join("other.obj");
    let (p, t) = cone(8);
    write_obj(&b, &p, &t);
    let frames = dir.join("frames");
    refused(
        &dir,
        &[
            os("interpolate"),
            os("--pose"),
            a.as_os_str(),
            os("--pose"),
            b.as_os_str(),
            os("--method"),
            os("linear"),
            os("--animate"),
            os("100000"),
            os("--out-dir"),
            frames.as_os_str(),
        ],
        &[&a, &b],
        &[],
        &["connectivity"],
    );
    assert!(!frames.exists(), "the frame folder was left behind");
}

/// A tetrahedron, scaled by `s`.
fn tetrahedron(s: f32) -> (Vec<deform_core::glam::Vec3>, Vec<[u32; 3]>) {
    (
        vec![
            v3(0.0, 0.0, 0.0),
            v3(s, 0.0, 0.0),
            v3(0.0, s, 0.0),
            v3(0.0, 0.0, s),
        ],
        vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
    )
}

// issue 34, item 7
#[test]
fn a_report_over_a_gltf_inputs_buffer_is_refused() {
    let dir = folder("report-over-buffer");
    let (p, t) = tetrahedron(1.0);
    let gltf =
        String::from_utf8(deform_core::io::gltf::to_bytes("m.gltf".as_ref(), &p, &t, &[]).unwrap())
            .unwrap();
    let start = gltf.find("data:").unwrap();
    let end = start + gltf[start..].find('"').unwrap();
    let embedded = deform_core::io::read_mesh_bytes(gltf.as_bytes(), "m.gltf".as_ref()).unwrap();
    // the same bytes as an external file beside it
    let bin: Vec<u8> = {
        let mut b = Vec::new();
        let normals = deform_core::mesh::vertex_normals(&p, &t);
        for v in embedded.positions.iter().chain(&normals) {
            v.to_array().iter().for_each(|c| b.extend(c.to_le_bytes()));
        }
        t.iter().flatten().for_each(|i| b.extend(i.to_le_bytes()));
        b
    };
    std::fs::write(dir.join("m.bin"), &bin).unwrap();
    let mesh = dir.join("m.gltf");
    std::fs::write(&mesh, format!("{}m.bin{}", &gltf[..start], &gltf[end..])).unwrap();
    assert_eq!(deform_core::io::read_mesh_data(&mesh).unwrap(), embedded);
    let cons = dir.join("c.txt");
    std::fs::write(&cons, "0 0 0 0\n3 0 0 1.5\n").unwrap();
    let out = dir.join("out.obj");
    let bin_path = dir.join("m.bin");
    arap_refused(
        &dir,
        &mesh,
        &cons,
        &out,
        &[os("--report"), bin_path.as_os_str()],
        &["would overwrite the input", "m.bin"],
    );
    assert_eq!(std::fs::read(dir.join("m.bin")).unwrap(), bin);
}

// issue 34, item 8
#[test]
fn a_destination_that_cannot_be_written_is_found_before_any_work_and_nothing_is_left() {
    let dir = folder("destinations");
    let mesh = assets().join("meshes/spot.obj");
    let cons = assets().join("constraints/spot.txt");
    let out = dir.join("out.obj");
    let report = dir.join("no-such-folder").join("r.json");
    arap_refused(
        &dir,
        &mesh,
        &cons,
        &out,
        &[os("--report"), report.as_os_str()],
        &["no-such-folder"],
    );
    // a later frame that cannot be written (a folder is in its way): no frame is left
    let cyl = assets().join("poses/cylinder-skinning");
    let (a, b) = (cyl.join("cylinder.obj"), cyl.join("cylinder-2.obj"));
    let frames = dir.join("frames");
    std::fs::create_dir_all(frames.join("frame_0002.obj")).unwrap();
    refused(
        &dir,
        &[
            os("interpolate"),
            os("--pose"),
            a.as_os_str(),
            os("--pose"),
            b.as_os_str(),
            os("--method"),
            os("linear"),
            os("--animate"),
            os("4"),
            os("--out-dir"),
            frames.as_os_str(),
        ],
        &[&a, &b],
        &[],
        &["frame_0002.obj"],
    );
    let left: Vec<_> = std::fs::read_dir(&frames)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left, vec![std::ffi::OsString::from("frame_0002.obj")]);
}

// issue 34, item 9
#[test]
fn a_file_size_limit_is_an_error_and_leaves_no_temporary_file() {
    let dir = folder("file-size");
    let mesh = assets().join("meshes/spot.obj");
    let out = dir.join("out.obj");
    let o = deform_with_limits(
        "ulimit -f 8",
        &[
            os("denoise"),
            os("--mesh"),
            mesh.as_os_str(),
            os("--iterations"),
            os("1"),
            os("-o"),
            out.as_os_str(),
        ],
    );
    let err = outcome("ulimit -f", &o).expect("the output is larger than the limit");
    assert!(err.contains("out.obj"), "{err}");
    assert!(!out.exists());
    no_temporaries(&dir);
    // a transfer that fails at its write says so in one line, not after its per-pose notes
    let glb = dir.join("out.glb");
    let (args, _) = cylinder_transfer(&glb);
    let args: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
    let o = deform_with_limits("ulimit -f 8", &args);
    let err = outcome("transfer under ulimit -f", &o).expect("the output is larger than the limit");
    assert!(err.contains("out.glb"), "{err}");
    assert!(!glb.exists());
    no_temporaries(&dir);
}

// issue 34, item 10
#[test]
fn a_blend_far_outside_its_poses_is_refused_not_written() {
    let dir = folder("plausible");
    let cyl = assets().join("poses/cylinder-skinning");
    // (at 0.95 towards cylinder-1, the reduced blend put vertices 19 half-diagonals out)
    let (a, b) = (cyl.join("cylinder.obj"), cyl.join("cylinder-1.obj"));
    let bounds = |paths: &[&Path]| {
        let mut all = Vec::new();
        for p in paths {
            all.extend(deform_core::io::read_mesh_data(p).unwrap().positions);
        }
        deform_core::mesh::bounding_box(&all)
    };
    let (lo, hi) = bounds(&[&a, &b]);
    let (centre, radius) = ((lo + hi) * 0.5, (hi - lo).length() * 0.5);
    let out = dir.join("out.obj");
    for w in ["0.05,0.95", "0.5,0.5", "0.95,0.05"] {
        let o = deform_limited(&[
            os("interpolate"),
            os("--pose"),
            a.as_os_str(),
            os("--pose"),
            b.as_os_str(),
            os("--method"),
            os("reduced"),
            os("--weights"),
            os(w),
            os("-o"),
            out.as_os_str(),
        ]);
        match outcome(w, &o) {
            None => {
                let d = deform_core::io::read_mesh_data(&out).unwrap();
                let far = d
                    .positions
                    .iter()
                    .map(|p| p.distance(centre))
                    .fold(0.0, f32::max);
                assert!(
                    far <= 4.0 * radius,
                    "{w}: a vertex {far} from the centre, radius {radius}"
                );
            }
            // refused by the CLI's plausibility guard, or by the method's own
            Some(err) => assert!(!out.exists(), "{err}"),
        }
        let _ = std::fs::remove_file(&out);
    }
}

// issue 34, item 11
#[test]
fn transfer_into_an_obj_file_is_refused() {
    let dir = folder("transfer-obj");
    let out = dir.join("out.obj");
    let (args, (source, pose)) = cylinder_transfer(&out);
    let args: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
    refused(
        &dir,
        &args,
        &[&source, &pose],
        &[&out],
        &["out.obj", ".glb or .gltf"],
    );
}

// issue 34, item 12
#[test]
fn coordinates_near_1e19_are_measured_in_double_precision() {
    let dir = folder("huge");
    let mesh = dir.join("huge.obj");
    let (p, t) = tetrahedron(2e19);
    write_obj(&mesh, &p, &t);
    let cons = dir.join("c.txt");
    std::fs::write(&cons, "0 0 0 0\n1 2e19 0 0\n2 0 2e19 0\n3 0 0 3e19\n").unwrap();
    let out = dir.join("out.obj");
    let o = deform_limited(&[
        os("arap"),
        os("--mesh"),
        mesh.as_os_str(),
        os("--constraints"),
        cons.as_os_str(),
        os("-o"),
        out.as_os_str(),
    ]);
    if outcome("arap at 2e19", &o).is_none() {
        let d = deform_core::io::read_mesh_data(&out).unwrap();
        for i in 0..4 {
            for j in 0..i {
                assert_ne!(
                    d.positions[i], d.positions[j],
                    "vertices {i} and {j} were merged"
                );
            }
        }
    }
    let o = deform_limited(&[os("info"), os("--mesh"), mesh.as_os_str()]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success());
    assert!(text.contains("degenerate triangles: 0"), "{text}");
    // poisson-deform tells the moved vertex from the ones at rest
    let transform = dir.join("t.txt");
    std::fs::write(&transform, "1 0 0 0\n0 1 0 0\n0 0 1 1e19\n0 0 0 1\n").unwrap();
    let o = deform_limited(&[
        os("poisson-deform"),
        os("--mesh"),
        mesh.as_os_str(),
        os("--constraints"),
        cons.as_os_str(),
        os("--handle-transform"),
        transform.as_os_str(),
        os("-o"),
        out.as_os_str(),
    ]);
    if let Some(err) = outcome("poisson-deform at 2e19", &o) {
        assert!(!err.contains("no handle vertex"), "{err}");
    }
}

// issue 34, item 14
#[test]
fn a_bake_larger_than_a_glb_holds_is_refused_before_it_is_computed() {
    let dir = folder("huge-bake");
    // a 420 x 420 grid: 176,400 vertices; 1,024 targets of it need 4.3 GB
    let k = 420u32;
    let p: Vec<_> = (0..k * k)
        .map(|i| v3((i % k) as f32, (i / k) as f32, 0.0))
        .collect();
    let mut t = Vec::new();
    for y in 0..k - 1 {
        for x in 0..k - 1 {
            let v = y * k + x;
            t.push([v, v + 1, v + k]);
            t.push([v + 1, v + k + 1, v + k]);
        }
    }
    let (a, b) = (dir.join("a.obj"), dir.join("b.obj"));
    write_obj(&a, &p, &t);
    let lifted: Vec<_> = p.iter().map(|v| *v + v3(0.0, 0.0, 1.0)).collect();
    write_obj(&b, &lifted, &t);
    let bake = vec!["0,1"; 1024].join(";");
    let out = dir.join("out.glb");
    refused(
        &dir,
        &[
            os("interpolate"),
            os("--pose"),
            a.as_os_str(),
            os("--pose"),
            b.as_os_str(),
            os("--method"),
            os("linear"),
            os("--bake"),
            os(&bake),
            os("-o"),
            out.as_os_str(),
        ],
        &[&a, &b],
        &[&out],
        &["out.glb", "GLB"],
    );
}

// issue 34, item 15
#[test]
fn an_empty_bake_list_is_refused() {
    let dir = folder("empty-bake");
    let cyl = assets().join("poses/cylinder-skinning");
    let (a, b) = (cyl.join("cylinder.obj"), cyl.join("cylinder-2.obj"));
    let out = dir.join("out.glb");
    for list in [";", " ; ;"] {
        refused(
            &dir,
            &[
                os("interpolate"),
                os("--pose"),
                a.as_os_str(),
                os("--pose"),
                b.as_os_str(),
                os("--bake"),
                os(list),
                os("-o"),
                out.as_os_str(),
            ],
            &[&a, &b],
            &[&out],
            &["--bake", "no weight vector"],
        );
    }
}

// issue 34, item 16
#[test]
fn long_tokens_and_escape_sequences_are_quoted_short_and_escaped() {
    let dir = folder("tokens");
    let hostile = format!("\u{1b}[2J\u{1b}]0;owned\u{7}{}", "9".repeat(900_000));
    let mesh = dir.join("m.obj");
    std::fs::write(
        &mesh,
        format!("v 0 0 0\nv 1 0 0\nv 0 {hostile} 0\nf 1 2 3\n"),
    )
    .unwrap();
    let cons = dir.join("c.txt");
    std::fs::write(&cons, "0 0 0 0\n").unwrap();
    let out = dir.join("out.obj");
    arap_refused(&dir, &mesh, &cons, &out, &[], &["m.obj", "line 3"]);
    let good = assets().join("meshes/spot.obj");
    let bad_cons = dir.join("bad.txt");
    std::fs::write(&bad_cons, format!("0 {hostile} 0 0\n")).unwrap();
    arap_refused(&dir, &good, &bad_cons, &out, &[], &["bad.txt", "line 1"]);
    let cyl = assets().join("poses/cylinder-skinning");
    let source = cyl.join("cylinder.obj");
    let markers = dir.join("markers.txt");
    std::fs::write(&markers, format!("0 {hostile}\n")).unwrap();
    refused(
        &dir,
        &[
            os("transfer"),
            os("--source-ref"),
            source.as_os_str(),
            os("--source-pose"),
            cyl.join("cylinder-2.obj").as_os_str(),
            os("--target-ref"),
            good.as_os_str(),
            os("--markers"),
            markers.as_os_str(),
            os("-o"),
            dir.join("out.glb").as_os_str(),
        ],
        &[&source, &markers],
        &[],
        &["markers.txt", "line 1"],
    );
}

// issue 34, item 17 (a long output name)
#[test]
fn an_output_name_of_250_characters_is_written() {
    let dir = folder("long-name");
    let mesh = assets().join("meshes/spot.obj");
    // (the temporary file's suffix took it past the file system's 255 bytes)
    let out = dir.join(format!("{}.obj", "o".repeat(246)));
    let o = deform_limited(&[
        os("denoise"),
        os("--mesh"),
        mesh.as_os_str(),
        os("--iterations"),
        os("1"),
        os("-o"),
        out.as_os_str(),
    ]);
    assert_eq!(outcome("a 250-character name", &o), None);
    assert!(out.exists());
    no_temporaries(&dir);
}

// issue 34, item 18
#[test]
fn messages_say_what_is_wrong() {
    let dir = folder("messages");
    let spot = assets().join("meshes/spot.obj");
    let out = dir.join("out.obj");
    // the option by its name
    refused(
        &dir,
        &[
            os("denoise"),
            os("--mesh"),
            spot.as_os_str(),
            os("--normal-iterations"),
            os("0"),
            os("-o"),
            out.as_os_str(),
        ],
        &[&spot],
        &[&out],
        &["--normal-iterations"],
    );
    for (option, value) in [
        ("--sigma", "0"),
        ("--spatial-sigma", "-1"),
        ("--screening", "-1"),
    ] {
        refused(
            &dir,
            &[
                os("denoise"),
                os("--mesh"),
                spot.as_os_str(),
                os(&format!("{option}={value}")),
                os("-o"),
                out.as_os_str(),
            ],
            &[&spot],
            &[&out],
            &[option],
        );
    }
    // a shear with determinant 1 is invertible
    let bar = fixtures().join("bar5000.obj");
    let cons = fixtures().join("bar5000.txt");
    let shear = dir.join("shear.txt");
    std::fs::write(&shear, "1 20000 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n").unwrap();
    let o = deform_limited(&[
        os("poisson-deform"),
        os("--mesh"),
        bar.as_os_str(),
        os("--constraints"),
        cons.as_os_str(),
        os("--handle-transform"),
        shear.as_os_str(),
        os("-o"),
        out.as_os_str(),
    ]);
    if let Some(err) = outcome("a shear", &o) {
        assert!(!err.contains("determinant is zero"), "{err}");
    }
    let _ = std::fs::remove_file(&out);
    // the path once
    let o = deform_limited(&[os("info"), os("--mesh"), os("/dev/stdin")]);
    let err = outcome("/dev/stdin", &o).unwrap();
    assert_eq!(err.matches("/dev/stdin").count(), 1, "{err}");
    // a vertex no triangle uses does not stop a denoise
    let mesh = dir.join("spare.obj");
    let (mut p, t) = cone(12);
    p.push(v3(5.0, 5.0, 5.0));
    write_obj(&mesh, &p, &t);
    let o = deform_limited(&[
        os("denoise"),
        os("--mesh"),
        mesh.as_os_str(),
        os("-o"),
        out.as_os_str(),
    ]);
    assert_eq!(outcome("an unreferenced vertex", &o), None);
    let d = deform_core::io::read_mesh_data(&out).unwrap();
    assert_eq!(d.positions.last(), p.last());
}
