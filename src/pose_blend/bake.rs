//! [`PoseBlendState::bake`]: blends sampled into morph targets, for playback at no CPU cost.

use bevy::mesh::Mesh;
use bevy::mesh::morph::{MAX_MORPH_WEIGHTS, MorphAttributes};
use bevy::prelude::*;
use deform_core::interpolation::{DihedralParams, InterpolationMethod};

use super::state::{BlendPhase, BlendReady};
use super::{BlendMethod, PoseBlendError, PoseBlendState};
use crate::convert::MeshConversionError;

impl PoseBlendState {
    /// Samples blends into morph targets: a copy of `mesh` (the [`PoseBlend`](super::PoseBlend)'s mesh, as the
    /// entity's `Mesh3d` now holds it) at the reference pose, with one morph target (position and
    /// normal deltas) per weight vector in `samples`, named after its weights. Play it back with
    /// Bevy's `MorphWeights` (and `MeshMorphWeights`) at no CPU cost: weight 1 on target k shows
    /// sample k.
    pub fn bake(
        &self,
        mesh: &Mesh,
        method: BlendMethod,
        samples: &[Vec<f32>],
    ) -> Result<Mesh, PoseBlendError> {
        let BlendPhase::Ready(ready) = &self.phase else {
            return Err(PoseBlendError::NotReady);
        };
        if samples.len() > MAX_MORPH_WEIGHTS {
            return Err(PoseBlendError::TooManySamples {
                count: samples.len(),
            });
        }
        let (base, base_normals, targets) = sample(ready, method, samples)?;
        let map = ready.welded.to_welded();
        let mut baked = copy_without_morph_targets(mesh).map_err(MeshConversionError::from)?;
        let (positions, normals): (Vec<[f32; 3]>, Vec<[f32; 3]>) = map
            .iter()
            .map(|&v| {
                (
                    base[v as usize].to_array(),
                    base_normals[v as usize].to_array(),
                )
            })
            .unzip();
        baked.insert_attribute(Mesh::ATTRIBUTE_POSITION, positions);
        baked.insert_attribute(Mesh::ATTRIBUTE_NORMAL, normals);
        baked.set_morph_targets(targets);
        baked.set_morph_target_names(
            samples
                .iter()
                .map(|w| {
                    let w: Vec<String> = w.iter().map(|x| format!("{x}")).collect();
                    format!("{method:?} {}", w.join(","))
                })
                .collect(),
        );
        Ok(baked)
    }
}

/// What [`sample`] gives: the reference pose's welded positions and normals, and the morph
/// targets.
type Samples = (Vec<Vec3>, Vec<Vec3>, Vec<MorphAttributes>);

/// The reference pose's positions and normals (welded), and one morph target per mesh vertex
/// and sample, target-major: the blend of each weight vector in `samples`, converged.
fn sample(
    ready: &BlendReady,
    method: BlendMethod,
    samples: &[Vec<f32>],
) -> Result<Samples, PoseBlendError> {
    let triangles = ready.welded.mesh().triangles();
    let map = ready.welded.to_welded();
    let mut ws = ready.interp.workspace();
    // offline: the frame solve runs to convergence, not to a frame's budget
    ws.set_dihedral_params(DihedralParams::converged());
    let mut out = vec![Vec3::ZERO; ready.interp.vertex_count()];
    let reference = ready.interp.reference();
    let mut base_weights = vec![0.0; ready.interp.pose_count()];
    base_weights[reference] = 1.0;
    ready.interp.blend(
        InterpolationMethod::Linear,
        &base_weights,
        &mut out,
        &mut ws,
    )?;
    let base = out.clone();
    let base_normals = deform_core::mesh::vertex_normals(&base, triangles);
    let mut targets = Vec::with_capacity(samples.len() * map.len());
    let mut w = Vec::new();
    for weights in samples {
        ready.pose_weights(weights, &mut w)?;
        ready.interp.blend(method.core(), &w, &mut out, &mut ws)?;
        let normals = deform_core::mesh::vertex_normals(&out, triangles);
        targets.extend(map.iter().map(|&v| {
            let v = v as usize;
            MorphAttributes {
                position: out[v] - base[v],
                normal: normals[v] - base_normals[v],
                ..Default::default()
            }
        }));
    }
    Ok((base, base_normals, targets))
}

/// `mesh`'s attributes and indices in a new mesh, without its morph targets.
pub(super) fn copy_without_morph_targets(mesh: &Mesh) -> Result<Mesh, bevy::mesh::MeshAccessError> {
    let mut copy = Mesh::new(mesh.primitive_topology(), mesh.asset_usage);
    for (attribute, values) in mesh.try_attributes()? {
        copy.insert_attribute(*attribute, values.clone());
    }
    if let Some(indices) = mesh.try_indices_option()? {
        copy.insert_indices(indices.clone());
    }
    Ok(copy)
}
