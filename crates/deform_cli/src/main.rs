//! `deform`: shape deformation on mesh files.
//!
//! ```text
//! deform arap --mesh IN --constraints C.txt [--iterations N] [--tolerance T]
//!             [--energy spokes|spokes-and-rims|smooth-rotations] [--alpha A] [--accelerate]
//!             [--threads N] -o OUT.obj [--report R.json]
//! deform poisson-deform --mesh IN --constraints C.txt|C.sel --handle-transform H.txt -o OUT.obj
//! deform denoise --mesh IN [--iterations N] [--sigma S] -o OUT.obj
//! deform interpolate --pose P0 --pose P1 [--pose ...] (--weights w0,w1,... | --bake "w;w;...")
//!                    [--method linear|poisson|dihedral] [--reference INDEX] [--threads T] -o OUT
//! deform interpolate --pose A --pose B --animate N [--method M] [--threads T] [--report R.json]
//!                    (-o LAST.obj | --out-dir DIR)
//! deform transfer --source-ref S0 --source-pose S1 [--source-pose ...] --target-ref T0
//!                 (--out-dir DIR | -o OUT.glb)
//! deform info --mesh IN
//! ```

mod arap_cmd;
mod constraints;
mod input;
mod interpolate_cmd;
mod output;
mod poisson_cmd;
mod transfer_cmd;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use deform_core::poisson::DenoiseParams;

#[derive(Parser)]
#[command(
    name = "deform",
    version,
    about = "Shape deformation on mesh files (As-Rigid-As-Possible and friends)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// As-Rigid-As-Possible deformation with constrained vertices.
    Arap(ArapArgs),
    /// Poisson (gradient-domain) deformation: a handle region's transform propagated over the
    /// mesh by geodesic weights (Yu et al. 2004).
    PoissonDeform(PoissonDeformArgs),
    /// Denoising: bilateral filtering of the face normals, then Poisson reconstruction.
    Denoise(DenoiseArgs),
    /// Blends poses of one mesh (same connectivity) with weights; weights outside [0, 1]
    /// extrapolate.
    Interpolate(InterpolateArgs),
    /// Deformation transfer (Sumner & Popović 2004) onto a target with the source's connectivity:
    /// one OBJ per pose, or a glTF/GLB of the target with one morph target per pose.
    Transfer(TransferArgs),
    /// Prints a mesh's counts and problems (degenerate triangles, non-manifold elements...).
    Info {
        /// Mesh file: OBJ, OFF, PLY, glTF or GLB.
        #[arg(long)]
        mesh: PathBuf,
    },
}

/// The energy to minimise.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum EnergyArg {
    /// Sorkine & Alexa 2007.
    Spokes,
    /// Chao et al. 2010.
    SpokesAndRims,
    /// Levi & Gotsman 2014 (weight --alpha).
    SmoothRotations,
}

/// Accelerators.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum AcceleratorArg {
    /// Plain local/global iterations.
    None,
    /// L-BFGS with the Laplacian as initial Hessian and an Armijo line search.
    Lbfgs,
    /// Anderson acceleration with an energy safeguard.
    Anderson,
}

/// Initial guesses.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum InitArg {
    /// The input with the constrained vertices moved.
    Moved,
    /// Propagated handle rotations in the first iteration.
    Propagate,
}

/// Weight conventions.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum WeightsArg {
    /// ½(cot α + cot β), negative values kept.
    Cotangent,
    /// Each cotangent clamped at zero.
    Clamped,
}

/// Arguments of `deform arap`.
#[derive(clap::Args, Debug)]
pub struct ArapArgs {
    /// Input mesh: OBJ, OFF, PLY, glTF or GLB.
    #[arg(long)]
    pub mesh: PathBuf,
    /// Constrained vertices, one per line: `index x y z` (0-based index into the file's vertex
    /// list; `#` starts a comment). Vertices not listed are free.
    #[arg(long)]
    pub constraints: PathBuf,
    /// Local/global iterations (at most 1,000,000).
    #[arg(long, default_value_t = 10)]
    pub iterations: usize,
    /// Stop early when an iteration lowers the energy by less than this fraction (0: never).
    #[arg(long, default_value_t = 0.0)]
    pub tolerance: f64,
    /// Deformation energy.
    #[arg(long, value_enum, default_value_t = EnergyArg::Spokes)]
    pub energy: EnergyArg,
    /// Rotation-smoothness weight of the smooth-rotations energy.
    #[arg(long, default_value_t = 0.01)]
    pub alpha: f64,
    /// Accelerated solve: L-BFGS preconditioned by the Laplacian, started by propagating the
    /// handles' rotations (same as `--accelerator lbfgs --init propagate`).
    #[arg(long)]
    pub accelerate: bool,
    /// Accelerator: none, lbfgs (L-BFGS with line search) or anderson (safeguarded Anderson).
    #[arg(long, value_enum)]
    pub accelerator: Option<AcceleratorArg>,
    /// History length of the accelerator (at most 64).
    #[arg(long, default_value_t = 8)]
    pub history: usize,
    /// Start: `moved` (the input with constrained vertices moved, libigl's convention) or
    /// `propagate` (the first iteration interpolates the handles' rotations over the mesh).
    #[arg(long, value_enum)]
    pub init: Option<InitArg>,
    /// Threads: 1 runs single-threaded, 0 every core the process may use (its CPU affinity and
    /// quota respected: one core runs single-threaded), at most 1,024.
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Cotangent weights: `cotangent` keeps negative ones (libigl's convention, so results
    /// compare one to one); `clamped` clamps each cotangent at zero (CGAL's; the library's
    /// default, robust on meshes with bad triangles).
    #[arg(long, value_enum, default_value_t = WeightsArg::Cotangent)]
    pub weights: WeightsArg,
    /// Do not merge coincident vertices (by default they are welded so seams stay closed).
    #[arg(long)]
    pub no_weld: bool,
    /// Output mesh (OBJ, glTF or GLB), in the input's vertex order and faces.
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
    /// JSON report: counts, precompute seconds, per-iteration seconds and energies.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Solve in a linear subspace of M affine transforms (1 to 256; biharmonic weights, one
    /// function per constrained region and the rest spread over the mesh): real-time ARAP, an
    /// iteration's cost independent of the vertex count. Spokes or spokes-and-rims energy; the
    /// accelerator and start options do not apply. The report adds the subspace's certificate:
    /// its energy measured in full space and, unless --no-compare, its distance from the full
    /// solver's result and its energy ratio, against the bounds (2 % of the diagonal, 1.5x).
    #[arg(long, value_name = "M")]
    pub subspace: Option<usize>,
    /// Rotation clusters of the subspace's local step (with --subspace; 1 to 4,096, at most the
    /// vertex count).
    #[arg(long, value_name = "C", default_value_t = 100)]
    pub clusters: usize,
    /// With --subspace: do not solve the full system to compare with (the certificate then has
    /// the full-space energy only).
    #[arg(long, requires = "subspace")]
    pub no_compare: bool,
}

/// Arguments of `deform poisson-deform`.
#[derive(clap::Args, Debug)]
pub struct PoissonDeformArgs {
    /// Input mesh: OBJ, OFF, PLY, glTF or GLB.
    #[arg(long)]
    pub mesh: PathBuf,
    /// The fixed and handle vertices: a constraints file as for `deform arap` (`index x y z`; a
    /// vertex listed at its rest position is fixed, any other belongs to the handle, and the
    /// handle transform places it), or a deformation-survey `.sel` file (0 fixed, 1 free,
    /// 2 handle).
    #[arg(long)]
    pub constraints: PathBuf,
    /// The handle region's transform: a 4×4 matrix, row by row, acting on column vectors
    /// (rotation, scale and translation; `#` comments; the survey's `.def` files).
    #[arg(long)]
    pub handle_transform: PathBuf,
    /// Do not merge coincident vertices.
    #[arg(long)]
    pub no_weld: bool,
    /// Output mesh (OBJ, glTF or GLB).
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
}

/// Arguments of `deform denoise`.
#[derive(clap::Args, Debug)]
pub struct DenoiseArgs {
    /// Input mesh: OBJ, OFF, PLY, glTF or GLB.
    #[arg(long)]
    pub mesh: PathBuf,
    /// Outer iterations (normal filtering, then a Poisson reconstruction; at most 10,000).
    #[arg(long, default_value_t = DenoiseParams::default().iterations)]
    pub iterations: usize,
    /// Bilateral filter passes over the normals per iteration (at most 10,000).
    #[arg(long, default_value_t = DenoiseParams::default().normal_iterations)]
    pub normal_iterations: usize,
    /// Range width on normal differences (smaller keeps sharper features).
    #[arg(long, default_value_t = DenoiseParams::default().normal_sigma)]
    pub sigma: f64,
    /// Spatial width on centroid distances (default: mean distance between adjacent centroids).
    #[arg(long)]
    pub spatial_sigma: Option<f64>,
    /// Screening weight that holds the low frequencies in place (0: pin one vertex instead).
    #[arg(long, default_value_t = DenoiseParams::default().screening)]
    pub screening: f64,
    /// Threads: 1 runs single-threaded, 0 every core the process may use (its CPU affinity and
    /// quota respected: one core runs single-threaded), at most 1,024.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Do not merge coincident vertices.
    #[arg(long)]
    pub no_weld: bool,
    /// Output mesh (OBJ, glTF or GLB).
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
}

/// Interpolation methods.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum MethodArg {
    /// Per-vertex linear blend (what morph targets do).
    Linear,
    /// Poisson shape interpolation (Xu et al. 2005): rotations and stretches of the triangles
    /// blended, positions from one Poisson solve.
    Poisson,
    /// Dihedral angles and edge lengths (Winkler et al. 2010) reconstructed linearly (Wang et
    /// al. 2012): handles full turns.
    Dihedral,
    /// The dihedral method's reduced model: built once from converged dihedral blends along
    /// each pose's weight, then a spline of their coefficients a blend (a fraction of a
    /// millisecond); --refine counts its refinement iterations.
    Reduced,
}

/// Arguments of `deform interpolate`.
#[derive(clap::Args, Debug)]
pub struct InterpolateArgs {
    /// A pose: a mesh file with the same triangles as the others (give it once per pose).
    #[arg(long = "pose", required = true)]
    pub poses: Vec<PathBuf>,
    /// One weight per pose, comma-separated; what they leave (1 − Σw) goes to the reference pose.
    #[arg(
        long,
        allow_hyphen_values = true,
        required_unless_present_any = ["bake", "animate"]
    )]
    pub weights: Option<String>,
    /// Blending method.
    #[arg(long, value_enum, default_value_t = MethodArg::Poisson)]
    pub method: MethodArg,
    /// The pose the gradients are measured from (0-based).
    #[arg(long, default_value_t = 0)]
    pub reference: usize,
    /// Dihedral method: use the solved frames as they are instead of their closest rotations.
    #[arg(long)]
    pub no_orthonormalize: bool,
    /// Dihedral method: local/global refinements of the edge lengths after the linear solve;
    /// reduced method: refinement iterations of its coefficients (at most 10,000).
    #[arg(long, default_value_t = 0)]
    pub refine: usize,
    /// Bake blends into morph targets instead: weight vectors separated by `;` (each as in
    /// --weights), written as the reference pose with one named morph target (position and
    /// normal deltas) per blend; -o must then be .glb or .gltf. Bevy's `MorphWeights` play them
    /// back at no CPU cost.
    #[arg(long, allow_hyphen_values = true, conflicts_with = "weights")]
    pub bake: Option<String>,
    /// Play the weights from the first pose to the second in N steps (N + 1 frames, the first
    /// at the first pose), as a game would: frame after frame, warm-started from the frame
    /// before, with the per-frame solve budget the plugin's `PoseBlend` uses (at most 1,000,000).
    #[arg(long, value_name = "N", conflicts_with_all = ["weights", "bake"])]
    pub animate: Option<usize>,
    /// With --animate: hold each frame's dihedral frame solve to this many milliseconds, as
    /// `PoseBlend::time_budget_ms` does (no iteration starts that the last one's time says would
    /// end past it; a solve stopped short goes on in the next frame while the weights stay);
    /// at most 60,000.
    #[arg(
        long,
        value_name = "MS",
        requires = "animate",
        allow_negative_numbers = true
    )]
    pub time_budget_ms: Option<f64>,
    /// Threads for the dihedral method's frame solve (its preconditioner's nine right-hand sides
    /// split over two): 1 runs single-threaded, 0 every core the process may use (its CPU
    /// affinity and quota respected), at most 1,024. The other methods run on one thread.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Reduced method: save the reduced model (built, or loaded) into this file, for
    /// --load-model and for `ReducedInterpolator::from_bytes` in a game.
    #[arg(long, value_name = "FILE")]
    pub save_model: Option<PathBuf>,
    /// Reduced method: load the reduced model from this file instead of building it; a model
    /// of other poses is built again (with a warning), a damaged file is an error.
    #[arg(long, value_name = "FILE")]
    pub load_model: Option<PathBuf>,
    /// With --animate: write every frame into this folder (frame_0000.obj, ...).
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
    /// With --animate: write per-frame milliseconds, frame-solve iterations and the mean
    /// edge-length error against the blended lengths as JSON (with the reduced method, its
    /// certificate too).
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Output mesh (OBJ, glTF or GLB); with --animate, the last frame.
    #[arg(short = 'o', long = "output", required_unless_present = "out_dir")]
    pub output: Option<PathBuf>,
}

/// Arguments of `deform transfer`.
#[derive(clap::Args, Debug)]
pub struct TransferArgs {
    /// The source character at rest.
    #[arg(long)]
    pub source_ref: PathBuf,
    /// A pose of the source (same vertices and triangles as --source-ref); give it once per pose.
    #[arg(long = "source-pose", required = true)]
    pub source_poses: Vec<PathBuf>,
    /// The target at rest: with the source's triangles (same count and order), or any mesh when
    /// --markers or --correspondence is given.
    #[arg(long)]
    pub target_ref: PathBuf,
    /// Marker pairs for a target with other connectivity: one `source_index target_index` per line
    /// (0-based; spaces, a comma or a colon between; `#` comments; an optional first line with the
    /// count, as in Sumner's .cons files).
    #[arg(long)]
    pub markers: Option<PathBuf>,
    /// A saved triangle correspondence: read if the file exists, otherwise computed from
    /// --markers and written there.
    #[arg(long)]
    pub correspondence: Option<PathBuf>,
    /// Write one OBJ per pose into this folder, named after the pose files.
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
    /// Write the target with one named morph target per pose (.glb or .gltf), for Bevy's
    /// `MorphWeights` and glTF animations.
    #[arg(short = 'o', long = "output")]
    pub output: Option<PathBuf>,
}

fn main() -> ExitCode {
    output::ignore_file_size_signal();
    let cli = Cli::parse();
    // the commands' parallel work runs on a pool built here, so that a pool the system will not
    // start is an error (or, for `--threads 0`, one thread) rather than a panic later
    let threads = match &cli.command {
        Command::Arap(args) => args.threads,
        Command::Denoise(args) => args.threads,
        Command::Interpolate(args) => args.threads,
        _ => 1,
    };
    let result = input::with_threads(threads, move || match cli.command {
        Command::Arap(args) => arap_cmd::run(&args),
        Command::PoissonDeform(args) => poisson_cmd::run_deform(&args),
        Command::Denoise(args) => poisson_cmd::run_denoise(&args),
        Command::Interpolate(args) => interpolate_cmd::run(&args),
        Command::Transfer(args) => transfer_cmd::run(&args),
        Command::Info { mesh } => info(&mesh),
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}

fn info(path: &std::path::Path) -> Result<(), String> {
    let mesh = input::read_mesh(path)?;
    let d = mesh.diagnose();
    println!("vertices: {}", mesh.vertex_count());
    println!("triangles: {}", mesh.triangle_count());
    println!("components: {}", d.component_count);
    println!("boundary edges: {}", d.boundary_edges);
    println!("degenerate triangles: {}", d.degenerate_triangles.len());
    for t in d.degenerate_triangles.iter().take(10) {
        println!("  triangle {}: {:?}", t.triangle, t.kind);
    }
    println!("non-manifold edges: {}", d.non_manifold_edges.len());
    for e in d.non_manifold_edges.iter().take(10) {
        println!("  edge {} {}", e[0], e[1]);
    }
    println!("non-manifold vertices: {}", d.non_manifold_vertices.len());
    println!("unreferenced vertices: {}", d.unreferenced_vertices.len());
    Ok(())
}
