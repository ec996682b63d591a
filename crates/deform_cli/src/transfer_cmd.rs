//! `deform transfer`.

use deform_core::glam::Vec3;
use deform_core::io::{self, gltf::MorphTarget};
use deform_core::transfer::DeformationTransfer;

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
    let transfer = DeformationTransfer::new(&source_ref, &target_ref).map_err(|e| {
        format!(
            "{} onto {}: {e}",
            args.source_ref.display(),
            args.target_ref.display()
        )
    })?;
    // every pose is read and transferred before anything is written
    let mut ws = transfer.workspace();
    let mut results = Vec::with_capacity(args.source_poses.len());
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
        results.push(MorphTarget {
            name,
            positions: out,
        });
    }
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
