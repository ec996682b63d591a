//! Reading a Bevy [`Mesh`] into the core's types.

use bevy::asset::RenderAssetUsages;
use bevy::math::Vec3;
use bevy::mesh::{Indices, Mesh, MeshAccessError, PrimitiveTopology, VertexAttributeValues};
use deform_core::MeshError;
use thiserror::Error;

/// Why a [`Mesh`] cannot be deformed.
#[derive(Debug, Clone, Error)]
pub enum MeshConversionError {
    /// Only triangle lists are supported.
    #[error("the mesh's topology is {0:?}; only TriangleList meshes can be deformed")]
    Topology(PrimitiveTopology),
    /// The mesh has no `ATTRIBUTE_POSITION`.
    #[error("the mesh has no position attribute")]
    NoPositions,
    /// Positions are not `Float32x3`.
    #[error("the mesh's positions are not Float32x3")]
    PositionFormat,
    /// The mesh's data is not kept in the main world.
    #[error(
        "the mesh's data is not available in the main world (its asset usage is {0:?}; it needs MAIN_WORLD)"
    )]
    NotInMainWorld(RenderAssetUsages),
    /// Bevy refused access to the mesh data.
    #[error("mesh data access failed: {0}")]
    Access(#[from] MeshAccessError),
    /// The triangles refer to missing vertices, or coordinates are not finite.
    #[error(transparent)]
    Mesh(#[from] MeshError),
}

/// Positions (#V) and triangles of a triangle-list mesh, indexed or not.
pub fn mesh_triangles(mesh: &Mesh) -> Result<(Vec<Vec3>, Vec<[u32; 3]>), MeshConversionError> {
    if !mesh.asset_usage.contains(RenderAssetUsages::MAIN_WORLD) {
        return Err(MeshConversionError::NotInMainWorld(mesh.asset_usage));
    }
    if mesh.primitive_topology() != PrimitiveTopology::TriangleList {
        return Err(MeshConversionError::Topology(mesh.primitive_topology()));
    }
    let positions = match mesh.try_attribute(Mesh::ATTRIBUTE_POSITION) {
        Ok(VertexAttributeValues::Float32x3(p)) => {
            p.iter().map(|v| Vec3::from_array(*v)).collect::<Vec<_>>()
        }
        Ok(_) => return Err(MeshConversionError::PositionFormat),
        Err(MeshAccessError::NotFound) => return Err(MeshConversionError::NoPositions),
        Err(e) => return Err(e.into()),
    };
    let indices: Vec<u32> = match mesh.try_indices_option()? {
        Some(Indices::U16(i)) => i.iter().map(|&v| v as u32).collect(),
        Some(Indices::U32(i)) => i.clone(),
        None => (0..positions.len() as u32).collect(),
    };
    let triangles = indices
        .chunks_exact(3)
        .map(|t| [t[0], t[1], t[2]])
        .collect();
    Ok((positions, triangles))
}
