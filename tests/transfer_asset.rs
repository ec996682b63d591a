//! `.transfer` recipes as assets: loaded directly, and through the asset processor
//! (`AssetMode::Processed`), both giving the camel at rest and the horse's poses transferred.

use std::time::{Duration, Instant};

use bevy::asset::{AssetMode, LoadState};
use bevy::mesh::MeshPlugin;
use bevy::prelude::*;
use bevy_deform::prelude::*;

/// A fresh asset folder holding the horse, one pose, the camel, the markers and a recipe.
fn assets(name: &str) -> std::path::PathBuf {
    let data =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/poses/horse-camel");
    let dir = std::env::temp_dir().join(format!("bevy-deform-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("characters")).unwrap();
    for f in [
        "horse-reference.obj",
        "horse-04.obj",
        "camel-reference.obj",
        "horse_camel.cons",
    ] {
        std::fs::copy(data.join(f), dir.join("characters").join(f)).unwrap();
    }
    std::fs::write(
        dir.join("characters/camel.transfer"),
        "# the horse's pose 4 onto the camel\nsource: horse-reference.obj\npose: horse-04.obj\n\
         target: camel-reference.obj\nmarkers: horse_camel.cons\n",
    )
    .unwrap();
    dir
}

fn load(plugin: AssetPlugin) -> PoseSet {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        plugin,
        MeshPlugin,
        TransformPlugin,
        DeformPlugin::default(),
    ));
    app.finish();
    app.cleanup();
    let handle: Handle<PoseSet> = app
        .world()
        .resource::<AssetServer>()
        .load("characters/camel.transfer");
    let start = Instant::now();
    loop {
        app.update();
        let server = app.world().resource::<AssetServer>();
        match server.load_state(&handle) {
            LoadState::Loaded => break,
            LoadState::Failed(e) => panic!("{e}"),
            _ => {}
        }
        assert!(start.elapsed() < Duration::from_secs(120), "not loaded");
        std::thread::sleep(Duration::from_millis(5));
    }
    app.world()
        .resource::<Assets<PoseSet>>()
        .get(&handle)
        .unwrap()
        .clone()
}

fn check(set: &PoseSet) {
    let camel = deform_core::io::read_mesh(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/data/poses/horse-camel/camel-reference.obj"),
    )
    .unwrap();
    assert_eq!(set.poses.len(), 2, "the camel at rest and one pose");
    assert_eq!(set.poses[0], camel.positions());
    assert_eq!(set.poses[1].len(), camel.vertex_count());
    let moved = set.poses[1]
        .iter()
        .zip(camel.positions())
        .map(|(a, b)| a.distance(*b))
        .fold(0.0, f32::max);
    assert!(moved > 0.01 * camel.bounding_box_diagonal(), "{moved}");
}

#[test]
fn a_recipe_loads_as_the_transferred_pose_set() {
    let dir = assets("unprocessed");
    check(&load(AssetPlugin {
        file_path: dir.display().to_string(),
        ..default()
    }));
}

#[test]
fn the_asset_processor_transfers_once_and_saves_the_poses() {
    let dir = assets("processed");
    let set = load(AssetPlugin {
        file_path: dir.display().to_string(),
        processed_file_path: dir.join("imported").display().to_string(),
        mode: AssetMode::Processed,
        use_asset_processor_override: Some(true),
        ..default()
    });
    check(&set);
    // what the game reads is the processor's output, in the pose-set format
    let processed = std::fs::read(dir.join("imported/characters/camel.transfer")).unwrap();
    assert!(processed.starts_with(b"BDPOSES1"));
}
