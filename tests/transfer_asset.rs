//! `.transfer` recipes as assets: loaded directly, and through the asset processor
//! (`AssetMode::Processed`), both giving the target at rest and the source's pose transferred:
//! between bundled cylinders, and horse → camel behind `DEFORM_RESEARCH_DATA`.

use bevy::asset::{AssetMode, LoadState};
use bevy::mesh::MeshPlugin;
use bevy::prelude::*;
use bevy_deform::prelude::*;

/// The most frames a load may take: the processor's transfer runs on the IO pool while the
/// frames (each a few microseconds here) go on, so this is far more than any machine needs, only
/// so that a load that never ends fails instead of hanging.
const MAX_FRAMES: usize = 50_000_000;

/// Which characters a recipe carries poses between.
#[derive(Clone, Copy)]
enum Characters {
    /// Bundled: the skinned cylinder's pose 2 onto a broader, shorter cylinder (same
    /// connectivity, no markers).
    Cylinders,
    /// Research data behind `DEFORM_RESEARCH_DATA`: the horse's pose 4 onto the camel through
    /// Sumner's markers.
    HorseCamel,
}

/// A fresh asset folder holding a source, one pose, the target, the markers and a recipe.
fn assets(name: &str, characters: Characters) -> std::path::PathBuf {
    let pair = match characters {
        Characters::Cylinders => "cylinders",
        Characters::HorseCamel => "horse-camel",
    };
    // a folder per test and pair, since tests run in parallel
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("transfer-asset-{name}-{pair}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("characters")).unwrap();
    let recipe = match characters {
        Characters::Cylinders => {
            let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("assets/poses/cylinder-skinning");
            for f in ["cylinder.obj", "cylinder-2.obj"] {
                std::fs::copy(data.join(f), dir.join("characters").join(f)).unwrap();
            }
            let rest = deform_core::io::read_mesh(data.join("cylinder.obj")).unwrap();
            let broad: Vec<Vec3> = rest
                .positions()
                .iter()
                .map(|p| Vec3::new(1.6 * p.x, 0.7 * p.y, 1.3 * p.z))
                .collect();
            std::fs::write(
                dir.join("characters/target.obj"),
                deform_core::io::obj::to_string(&broad, rest.triangles()),
            )
            .unwrap();
            "# the cylinder's pose 2 onto a broader one\nsource: cylinder.obj\n\
             pose: cylinder-2.obj\ntarget: target.obj\n"
        }
        Characters::HorseCamel => {
            let data = std::path::PathBuf::from(
                std::env::var_os("DEFORM_RESEARCH_DATA")
                    .expect("this test reads research-only meshes: set DEFORM_RESEARCH_DATA"),
            )
            .join("poses/horse-camel");
            for f in ["horse-reference.obj", "horse-04.obj", "horse_camel.cons"] {
                std::fs::copy(data.join(f), dir.join("characters").join(f)).unwrap();
            }
            std::fs::copy(
                data.join("camel-reference.obj"),
                dir.join("characters/target.obj"),
            )
            .unwrap();
            "# the horse's pose 4 onto the camel\nsource: horse-reference.obj\npose: horse-04.obj\n\
             target: target.obj\nmarkers: horse_camel.cons\n"
        }
    };
    std::fs::write(dir.join("characters/target.transfer"), recipe).unwrap();
    dir
}

fn load(plugin: AssetPlugin) -> PoseSet {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        plugin,
        MeshPlugin,
        TransformPlugin,
        DeformPlugins,
    ));
    app.finish();
    app.cleanup();
    let handle: Handle<PoseSet> = app
        .world()
        .resource::<AssetServer>()
        .load("characters/target.transfer");
    // frames, not time: a transfer takes as long as the machine needs, and a load that never
    // ends fails after far more frames than any of these needs
    let mut loaded = false;
    for _ in 0..MAX_FRAMES {
        app.update();
        match app.world().resource::<AssetServer>().load_state(&handle) {
            LoadState::Loaded => {
                loaded = true;
                break;
            }
            LoadState::Failed(e) => panic!("{e}"),
            _ => std::thread::yield_now(),
        }
    }
    assert!(loaded, "not loaded after {MAX_FRAMES} frames");
    app.world()
        .resource::<Assets<PoseSet>>()
        .get(&handle)
        .unwrap()
        .clone()
}

/// The set holds the target at rest (as its file gives it) and one pose that moves it.
fn check(set: &PoseSet, dir: &std::path::Path) {
    let target = deform_core::io::read_mesh(dir.join("characters/target.obj")).unwrap();
    assert_eq!(set.poses.len(), 2, "the target at rest and one pose");
    assert_eq!(set.poses[0], target.positions());
    assert_eq!(set.poses[1].len(), target.vertex_count());
    let moved = set.poses[1]
        .iter()
        .zip(target.positions())
        .map(|(a, b)| a.distance(*b))
        .fold(0.0, f32::max);
    assert!(moved > 0.01 * target.bounding_box_diagonal(), "{moved}");
}

fn loads_directly(characters: Characters) {
    let dir = assets("unprocessed", characters);
    let set = load(AssetPlugin {
        file_path: dir.display().to_string(),
        ..default()
    });
    check(&set, &dir);
}

fn the_processor_runs_once(characters: Characters) {
    let dir = assets("processed", characters);
    let set = load(AssetPlugin {
        file_path: dir.display().to_string(),
        processed_file_path: dir.join("imported").display().to_string(),
        mode: AssetMode::Processed,
        use_asset_processor_override: Some(true),
        ..default()
    });
    check(&set, &dir);
    // what the game reads is the processor's output, in the pose-set format
    let processed = std::fs::read(dir.join("imported/characters/target.transfer")).unwrap();
    assert!(processed.starts_with(b"BDPOSES1"));
}

#[test]
fn a_recipe_loads_as_the_transferred_pose_set() {
    loads_directly(Characters::Cylinders);
}

#[test]
fn the_asset_processor_transfers_once_and_saves_the_poses() {
    the_processor_runs_once(Characters::Cylinders);
}

#[test]
#[ignore = "needs DEFORM_RESEARCH_DATA"]
fn a_horse_to_camel_recipe_loads_as_the_transferred_pose_set() {
    loads_directly(Characters::HorseCamel);
}

#[test]
#[ignore = "needs DEFORM_RESEARCH_DATA"]
fn the_asset_processor_transfers_the_horse_onto_the_camel() {
    the_processor_runs_once(Characters::HorseCamel);
}
