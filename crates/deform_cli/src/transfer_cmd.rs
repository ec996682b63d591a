//! `deform transfer`.

use std::path::{Path, PathBuf};

use deform_core::correspondence::{
    Correspondence, CorrespondenceParams, CorrespondenceStep, Provenance, parse_markers,
};
use deform_core::glam::Vec3;
use deform_core::io::{self, gltf::MorphTarget};
use deform_core::transfer::DeformationTransfer;
use indicatif::{ProgressBar, ProgressStyle};

use crate::{TransferArgs, input, output};

/// The name of pose `k`'s output: its file's stem.
fn pose_name(k: usize, path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| format!("pose{k}"))
}

pub fn run(args: &TransferArgs) -> Result<(), String> {
    // every output named and checked against the inputs and each other before any work
    let mut outputs: Vec<PathBuf> = match (&args.out_dir, &args.output) {
        (None, None) => return Err("give --out-dir DIR or -o OUT.glb".into()),
        (Some(_), Some(_)) => return Err("give --out-dir or -o, not both".into()),
        (None, Some(out)) => {
            // one file holding every pose: morph targets, which only glTF has
            if io::MeshFormat::from_path(out) != Some(io::MeshFormat::Gltf) {
                return Err(format!(
                    "{}: -o writes the target with one morph target per pose: it must be .glb or .gltf (--out-dir writes one OBJ per pose)",
                    out.display()
                ));
            }
            vec![out.clone()]
        }
        (Some(dir), None) => args
            .source_poses
            .iter()
            .enumerate()
            .map(|(k, p)| dir.join(format!("{}.obj", pose_name(k, p))))
            .collect(),
    };
    let mut inputs: Vec<&Path> = vec![&args.source_ref, &args.target_ref];
    inputs.extend(args.source_poses.iter().map(PathBuf::as_path));
    inputs.extend(args.markers.as_deref());
    if let Some(c) = &args.correspondence {
        // read when it exists and is current, written otherwise: either way not an output target
        outputs.push(c.clone());
    }
    let destinations: Vec<&Path> = outputs.iter().map(PathBuf::as_path).collect();
    output::refuse_overwrites(&inputs, &destinations)?;
    output::check_folders(&destinations, args.out_dir.as_deref())?;
    let read = |p: &PathBuf| input::read_mesh(p);
    let source_ref = read(&args.source_ref)?;
    let target_ref = read(&args.target_ref)?;
    let context = |e: String| {
        format!(
            "{} onto {}: {e}",
            args.source_ref.display(),
            args.target_ref.display()
        )
    };
    if let Some(out) = &args.output {
        output::check_glb_size(
            out,
            target_ref.vertex_count(),
            target_ref.triangle_count(),
            args.source_poses.len(),
        )?;
    }
    // what the run found, said once it has succeeded: a failure is one line
    let mut notes = Vec::new();
    let correspondence = correspondence(args, &source_ref, &target_ref, &mut notes)?;
    let transfer = match &correspondence {
        None => DeformationTransfer::new(&source_ref, &target_ref),
        Some((c, _)) => DeformationTransfer::with_correspondence(&source_ref, &target_ref, c),
    }
    .map_err(|e| context(e.to_string()))?;
    // every pose is read and transferred before anything is written
    let mut ws = transfer.workspace();
    let mut results = Vec::with_capacity(args.source_poses.len());
    let bar = progress(args.source_poses.len() as u64, "transferring poses");
    let rest_normals =
        deform_core::mesh::triangle_normals(target_ref.positions(), target_ref.triangles());
    for (k, path) in args.source_poses.iter().enumerate() {
        let pose = read(path)?;
        let mut out = vec![Vec3::ZERO; transfer.vertex_count()];
        transfer
            .transfer(k, pose.positions(), &mut out, &mut ws)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        let name = pose_name(k, path);
        let turned = deform_core::mesh::triangle_normals(&out, transfer.triangles())
            .iter()
            .zip(&rest_normals)
            .filter(|(a, b)| a.dot(**b) < 0.0)
            .count();
        let inverted = transfer.inverted_triangles(&out, &ws).len();
        notes.push(format!(
            "{name}: of {} target triangles, {turned} face more than 90° away from their rest \
             normal, {inverted} are inverted (against the normal the source's deformation gives them)",
            rest_normals.len()
        ));
        bar.inc(1);
        results.push(MorphTarget {
            name,
            positions: out,
        });
    }
    bar.finish_and_clear();
    let triangles = transfer.triangles();
    let mut staged = output::Staged::default();
    if let Some(dir) = &args.out_dir {
        staged.create_dir(dir)?;
        for (r, path) in results.iter().zip(&outputs) {
            staged.mesh(path, &r.positions, triangles)?;
        }
    } else if let Some(out) = &args.output {
        // the target at rest, with one named morph target per transferred pose
        staged.with_targets(out, target_ref.positions(), triangles, &results)?;
    }
    // a newly computed correspondence is saved with the poses, once every one is staged
    if let (Some(path), Some((c, true))) = (&args.correspondence, &correspondence) {
        let mut text = Vec::new();
        c.write(&mut text)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        staged.text(path, &String::from_utf8_lossy(&text))?;
    }
    staged.commit()?;
    for note in notes {
        eprintln!("{note}");
    }
    eprintln!(
        "{} poses transferred onto {} ({} vertices)",
        results.len(),
        args.target_ref.display(),
        transfer.vertex_count()
    );
    Ok(())
}

/// The correspondence `args` ask for: none (same connectivity), read from --correspondence when
/// it was made from these meshes and markers, or computed from --markers. The flag says whether
/// it was computed here (and so is to be saved to --correspondence).
fn correspondence(
    args: &TransferArgs,
    source: &deform_core::TriMesh,
    target: &deform_core::TriMesh,
    notes: &mut Vec<String>,
) -> Result<Option<(Correspondence, bool)>, String> {
    let markers = match &args.markers {
        Some(path) => {
            let text =
                std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
            Some(parse_markers(&text).map_err(|e| format!("{}: {e}", path.display()))?)
        }
        None => None,
    };
    if let Some(path) = args.correspondence.as_ref().filter(|p| p.exists()) {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let c = Correspondence::read(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        let now = Provenance::of(source, target, markers.as_deref().unwrap_or(&[]));
        let stale = match (c.made_from, &markers) {
            (Some(then), Some(_)) => then != now,
            (Some(then), None) => then.meshes != now.meshes,
            (None, _) => true,
        };
        if !stale {
            notes.push(format!(
                "{}: {} triangle pairs",
                path.display(),
                c.pairs.len()
            ));
            return Ok(Some((c, false)));
        }
        if markers.is_none() {
            return Err(format!(
                "{}: made from other meshes (or of unknown origin): give --markers to compute it again",
                path.display()
            ));
        }
        notes.push(format!(
            "{}: made from other meshes or markers: computing it again",
            path.display()
        ));
    }
    let Some(markers) = markers else {
        if let Some(path) = &args.correspondence {
            return Err(format!(
                "{} does not exist: give --markers to compute it",
                path.display()
            ));
        }
        return Ok(None);
    };
    let markers_path = args.markers.as_ref().expect("markers were read from it");
    let params = CorrespondenceParams::default();
    let solves = params.closest_point_weights.len() as u64 + 1;
    let bar = progress(solves + 1, "correspondence");
    let start = std::time::Instant::now();
    let (c, _) = Correspondence::compute(source, target, &markers, &params, &mut |step| {
        bar.inc(1);
        if let CorrespondenceStep::Solve { k, of } = step {
            bar.set_message(format!(
                "fitting the source to the target, solve {k} of {of}"
            ));
        } else {
            bar.set_message("matching triangles");
        }
    })
    .map_err(|e| format!("{}: {e}", markers_path.display()))?;
    bar.finish_and_clear();
    notes.push(format!(
        "correspondence: {} triangle pairs from {} markers in {:.2} s",
        c.pairs.len(),
        markers.len(),
        start.elapsed().as_secs_f64()
    ));
    Ok(Some((c, true)))
}

/// A progress bar on stderr (hidden when stderr is not a terminal).
fn progress(len: u64, what: &'static str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(what);
    bar
}
