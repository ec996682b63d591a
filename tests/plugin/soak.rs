//! The soak test: 10,000 frames of random handle moves, additions and removals on two
//! deformables sharing a mesh, a pose blend with random weights in [-0.5, 1.5], and the shared
//! mesh edited in place every 1,000 frames. Ignored by default (it runs for a while); CI runs
//! it with `cargo test --test plugin soak -- --ignored --nocapture`.

use bevy::mesh::VertexAttributeValues;
use bevy::prelude::*;
use bevy_deform::prelude::*;

use crate::common::*;

#[test]
#[ignore = "soak: 10,000 frames; run with --ignored"]
fn soak_ten_thousand_frames_of_random_edits() {
    const FRAMES: usize = 10_000;
    const WARM_UP: usize = 2_000;
    let mut app = app();
    let mut random = Random(0x5eed);
    let mesh = app
        .world_mut()
        .resource_mut::<Assets<Mesh>>()
        .add(bar_mesh());
    let deformables: Vec<Entity> = (0..2)
        .map(|k| {
            app.world_mut()
                .spawn((
                    Mesh3d(mesh.clone()),
                    Deformable::default(),
                    Transform::from_xyz(k as f32, 0.0, 0.0),
                ))
                .id()
        })
        .collect();
    // each handle: (entity, deformable, its rest placement in the world)
    let mut handles: Vec<(Entity, Entity, Vec3)> = Vec::new();
    let (rest, twisted) = bar_poses(&bar_mesh(), 2.0);
    let set = app
        .world_mut()
        .resource_mut::<Assets<PoseSet>>()
        .add(PoseSet {
            poses: vec![rest, twisted],
        });
    let blend_mesh = app
        .world_mut()
        .resource_mut::<Assets<Mesh>>()
        .add(bar_mesh());
    let blend = app
        .world_mut()
        .spawn((
            Mesh3d(blend_mesh),
            PoseBlend::new(set, vec![0.0, 1.0]).with_method(BlendMethod::Dihedral),
        ))
        .id();
    let (mut warm_cache, mut warm_memory, mut most_cache) = (0, 0, 0);
    // the largest energy of each 1,000 frames
    let mut energies = vec![0.0f64; FRAMES / 1000];
    for frame in 0..FRAMES {
        // add a handle (at most four per deformable) or remove one
        let owner = deformables[random.below(2)];
        let count = handles.iter().filter(|h| h.1 == owner).count();
        if random.below(25) == 0 && count < 4 {
            let origin = Vec3::new(if owner == deformables[0] { 0.0 } else { 1.0 }, 0.0, 0.0);
            let center = Vec3::new(0.0, random.range(-1.0, 1.0), 0.0);
            let radius = random.range(0.1, 0.3);
            let e = app
                .world_mut()
                .spawn((
                    DeformHandle::sphere(center, radius),
                    Transform::from_translation(origin + center),
                    HandleOf(owner),
                ))
                .id();
            handles.push((e, owner, origin + center));
        } else if random.below(40) == 0 && !handles.is_empty() {
            let (e, _, _) = handles.swap_remove(random.below(handles.len()));
            app.world_mut().entity_mut(e).despawn();
        }
        // move every handle a little, within reach of where it started
        for &(e, _, at) in &handles {
            let to = at
                + Vec3::new(
                    random.range(-0.3, 0.3),
                    random.range(-0.1, 0.1),
                    random.range(-0.3, 0.3),
                );
            app.world_mut().get_mut::<Transform>(e).unwrap().translation = to;
        }
        if frame % 10 == 0 {
            app.world_mut().get_mut::<PoseBlend>(blend).unwrap().weights =
                vec![0.0, random.range(-0.5, 1.5)];
        }
        if frame % 1000 == 999 {
            // the shared mesh, edited in place: a little longer or back
            let factor = if frame % 2000 == 999 {
                1.05
            } else {
                1.0 / 1.05
            };
            let mut meshes = app.world_mut().resource_mut::<Assets<Mesh>>();
            let mut asset = meshes.get_mut(&mesh).unwrap();
            if let Ok(VertexAttributeValues::Float32x3(p)) =
                asset.try_attribute_mut(Mesh::ATTRIBUTE_POSITION)
            {
                p.iter_mut().for_each(|v| v[1] *= factor);
            }
        }
        app.update();

        for &e in deformables.iter().chain([&blend]) {
            let shown = positions(&app, e);
            assert!(
                shown.iter().all(|p| p.is_finite()),
                "frame {frame}: a non-finite vertex on {e}"
            );
        }
        for &e in &deformables {
            let energy = app.world().get::<DeformableStats>(e).unwrap().energy;
            assert!(energy.is_finite(), "frame {frame}: energy {energy}");
            energies[frame / 1000] = energies[frame / 1000].max(energy);
        }
        let cache = diagnostic(app.world(), &DeformDiagnostics::CACHE_ENTRIES);
        if frame == WARM_UP {
            (warm_cache, warm_memory) = (cache, resident_bytes());
        }
        if frame >= WARM_UP {
            most_cache = most_cache.max(cache);
        }
    }
    let end_memory = resident_bytes();
    let cache = diagnostic(app.world(), &DeformDiagnostics::CACHE_ENTRIES);
    println!(
        "soak: {FRAMES} frames; cache entries {warm_cache} after warm-up, at most {most_cache}, \
         {cache} at the end; resident memory {:.1} MiB after warm-up, {:.1} MiB at the end; \
         largest energy per 1,000 frames {energies:.2?}",
        warm_memory as f64 / 1048576.0,
        end_memory as f64 / 1048576.0,
    );
    // two deformables with at most one layout in use and one computing each, plus the operators
    // (old and new while a rebuild runs)
    assert!(most_cache <= 12, "cache grew to {most_cache} entries");
    assert!(
        end_memory <= warm_memory + 32 * 1048576,
        "memory grew from {warm_memory} to {end_memory} bytes"
    );
    // the energy stays bounded: the handles jump about within 0.3 of their rest placements,
    // and no later stretch of frames reaches more than twice the worst of the first ones
    let early = energies[..WARM_UP / 1000]
        .iter()
        .copied()
        .fold(0.0, f64::max);
    let late = energies[WARM_UP / 1000..]
        .iter()
        .copied()
        .fold(0.0, f64::max);
    assert!(late <= 2.0 * early, "energy grew from {early} to {late}");
}
