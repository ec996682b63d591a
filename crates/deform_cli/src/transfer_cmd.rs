//! `deform transfer`.

use deform_core::correspondence::{
    Correspondence, CorrespondenceParams, CorrespondenceStep, parse_markers,
};
use deform_core::glam::Vec3;
use deform_core::io::{self, gltf::MorphTarget};
use deform_core::transfer::DeformationTransfer;
use indicatif::{ProgressBar, ProgressStyle};

use crate::{TransferArgs, input};

pub fn run(args: &TransferArgs) -> Result<(), String> {
    match (&args.out_dir, &args.output) {
        (None, None) => return Err("give --out-dir DIR or -o OUT.glb".into()),
        (Some(_), Some(_)) => return Err("give --out-dir or -o, not both".into()),
        (None, Some(out)) => input::check_output(out)?,
        (Some(_), None) => {}
    }
    let read = |p: &std::path::PathBuf| io::read_mesh(p).map_err(|e| e.to_string());
    let source_ref = read(&args.source_ref)?;
    let target_ref = read(&args.target_ref)?;
    let context = |e: String| {
        format!(
            "{} onto {}: {e}",
            args.source_ref.display(),
            args.target_ref.display()
        )
    };
    let transfer = match correspondence(args, &source_ref, &target_ref)? {
        None => DeformationTransfer::new(&source_ref, &target_ref),
        Some(c) => DeformationTransfer::with_correspondence(&source_ref, &target_ref, &c),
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
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| format!("pose{k}"));
        let turned = deform_core::mesh::triangle_normals(&out, transfer.triangles())
            .iter()
            .zip(&rest_normals)
            .filter(|(a, b)| a.dot(**b) < 0.0)
            .count();
        let inverted = transfer.inverted_triangles(&out, &ws).len();
        eprintln!(
            "{name}: of {} target triangles, {turned} face more than 90° away from their rest \
             normal, {inverted} are inverted (against the normal the source's deformation gives them)",
            rest_normals.len()
        );
        bar.inc(1);
        results.push(MorphTarget {
            name,
            positions: out,
        });
    }
    bar.finish_and_clear();
    let triangles = transfer.triangles();
    if let Some(dir) = &args.out_dir {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        for r in &results {
            let path = dir.join(format!("{}.obj", r.name));
            io::write_mesh(&path, &r.positions, triangles).map_err(|e| e.to_string())?;
        }
    } else if let Some(out) = &args.output {
        // the target at rest, with one named morph target per transferred pose
        io::gltf::write_with_targets(out, target_ref.positions(), triangles, &results)
            .map_err(|e| e.to_string())?;
    }
    eprintln!(
        "{} poses transferred onto {} ({} vertices)",
        results.len(),
        args.target_ref.display(),
        transfer.vertex_count()
    );
    Ok(())
}

/// The correspondence `args` ask for: none (same connectivity), read from --correspondence, or
/// computed from --markers (and saved to --correspondence when given).
fn correspondence(
    args: &TransferArgs,
    source: &deform_core::TriMesh,
    target: &deform_core::TriMesh,
) -> Result<Option<Correspondence>, String> {
    if let Some(path) = args.correspondence.as_ref().filter(|p| p.exists()) {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let c = Correspondence::read(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        eprintln!("{}: {} triangle pairs", path.display(), c.pairs.len());
        return Ok(Some(c));
    }
    let Some(markers_path) = &args.markers else {
        if let Some(path) = &args.correspondence {
            return Err(format!(
                "{} does not exist: give --markers to compute it",
                path.display()
            ));
        }
        return Ok(None);
    };
    let text = std::fs::read_to_string(markers_path)
        .map_err(|e| format!("{}: {e}", markers_path.display()))?;
    let markers = parse_markers(&text).map_err(|e| format!("{}: {e}", markers_path.display()))?;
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
    eprintln!(
        "correspondence: {} triangle pairs from {} markers in {:.2} s",
        c.pairs.len(),
        markers.len(),
        start.elapsed().as_secs_f64()
    );
    if let Some(path) = &args.correspondence {
        let file = std::fs::File::create(path).map_err(|e| format!("{}: {e}", path.display()))?;
        c.write(std::io::BufWriter::new(file))
            .map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(Some(c))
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
