//! Welding coincident vertices.
//!
//! glTF and most game meshes duplicate a vertex wherever its UV, normal or tangent is
//! discontinuous (seams, hard edges). A solver run on such a mesh sees the copies as unrelated
//! vertices and tears the seam open. [`WeldedMesh`] merges vertices closer than a tolerance
//! (relative to the bounding box diagonal) into one solver vertex and keeps the maps both ways,
//! so results are scattered back to every copy and the seam stays closed.

use std::collections::HashMap;

use glam::Vec3;

use crate::mesh::{MeshError, TriMesh};

/// Default weld tolerance, relative to the bounding box diagonal.
pub const DEFAULT_WELD_TOLERANCE: f32 = 1e-6;

/// A mesh with coincident vertices merged, and the maps between input and solver vertices.
///
/// Triangles are kept one to one (same count and order as the input), with their indices remapped;
/// a triangle that collapses in the weld keeps a repeated index, which the operators ignore.
#[derive(Debug, Clone)]
pub struct WeldedMesh {
    mesh: TriMesh,
    to_welded: Vec<u32>,
    to_input: Vec<u32>,
}

impl WeldedMesh {
    /// Welds `positions` (#V_in) and `triangles` with `relative_tolerance` × bounding-box diagonal.
    /// A tolerance of zero merges only bit-identical positions.
    pub fn new(
        positions: &[Vec3],
        triangles: &[[u32; 3]],
        relative_tolerance: f32,
    ) -> Result<Self, MeshError> {
        // Validate the input first, so errors name input elements.
        let input = TriMesh::new(positions.to_vec(), triangles.to_vec())?;
        // in f64: the diagonal of coordinates past 1e19 overflows f32
        let tol = (relative_tolerance.max(0.0) as f64 * input.bounding_box_diagonal_f64())
            .min(f32::MAX as f64)
            .max(0.0) as f32;
        let to_welded = weld_map(positions, tol);
        let welded_count = to_welded.iter().map(|&w| w as usize + 1).max().unwrap_or(0);
        let mut to_input = vec![u32::MAX; welded_count];
        for (i, &w) in to_welded.iter().enumerate() {
            if to_input[w as usize] == u32::MAX {
                to_input[w as usize] = i as u32;
            }
        }
        let welded_positions = to_input.iter().map(|&i| positions[i as usize]).collect();
        let welded_triangles = triangles
            .iter()
            .map(|t| t.map(|i| to_welded[i as usize]))
            .collect();
        let mesh = TriMesh::new(welded_positions, welded_triangles)?;
        Ok(Self {
            mesh,
            to_welded,
            to_input,
        })
    }

    /// No welding: every input vertex is its own solver vertex.
    pub fn identity(positions: &[Vec3], triangles: &[[u32; 3]]) -> Result<Self, MeshError> {
        let mesh = TriMesh::new(positions.to_vec(), triangles.to_vec())?;
        let ids: Vec<u32> = (0..positions.len() as u32).collect();
        Ok(Self {
            mesh,
            to_welded: ids.clone(),
            to_input: ids,
        })
    }

    /// Welds with [`DEFAULT_WELD_TOLERANCE`].
    pub fn with_default_tolerance(
        positions: &[Vec3],
        triangles: &[[u32; 3]],
    ) -> Result<Self, MeshError> {
        Self::new(positions, triangles, DEFAULT_WELD_TOLERANCE)
    }

    /// The welded mesh the solvers work on.
    pub fn mesh(&self) -> &TriMesh {
        &self.mesh
    }

    /// For each input vertex, its solver vertex (#V_in).
    pub fn to_welded(&self) -> &[u32] {
        &self.to_welded
    }

    /// For each solver vertex, the first input vertex merged into it (#V_welded).
    pub fn to_input(&self) -> &[u32] {
        &self.to_input
    }

    /// Number of input vertices.
    pub fn input_vertex_count(&self) -> usize {
        self.to_welded.len()
    }

    /// True if no vertex was merged.
    pub fn is_identity(&self) -> bool {
        self.to_input.len() == self.to_welded.len()
    }

    /// Copies per-solver-vertex values onto every input copy. `welded`: #V_welded, `input`: #V_in, out.
    pub fn scatter<T: Copy>(&self, welded: &[T], input: &mut [T]) {
        for (dst, &w) in input.iter_mut().zip(&self.to_welded) {
            *dst = welded[w as usize];
        }
    }

    /// Picks each solver vertex's value from its first input copy. `input`: #V_in, `welded`: #V_welded, out.
    pub fn gather<T: Copy>(&self, input: &[T], welded: &mut [T]) {
        for (dst, &i) in welded.iter_mut().zip(&self.to_input) {
            *dst = input[i as usize];
        }
    }
}

/// Maps each point to a dense cluster label; points within `tol` of a cluster's first point join it.
fn weld_map(points: &[Vec3], tol: f32) -> Vec<u32> {
    let mut labels = Vec::with_capacity(points.len());
    if tol == 0.0 {
        let mut seen: HashMap<[u32; 3], u32> = HashMap::with_capacity(points.len());
        for p in points {
            // +0.0 and -0.0 are the same position
            let key = (*p + Vec3::ZERO).to_array().map(f32::to_bits);
            let next = seen.len() as u32;
            labels.push(*seen.entry(key).or_insert(next));
        }
        return labels;
    }
    let cell = tol;
    let key = |p: Vec3| -> [i64; 3] { (p / cell).floor().to_array().map(|c| c as i64) };
    let mut grid: HashMap<[i64; 3], Vec<u32>> = HashMap::with_capacity(points.len());
    let mut representatives: Vec<Vec3> = Vec::new();
    for p in points {
        let k = key(*p);
        let mut found = None;
        'search: for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(cands) = grid.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                        for &c in cands {
                            if representatives[c as usize].distance(*p) <= tol {
                                found = Some(c);
                                break 'search;
                            }
                        }
                    }
                }
            }
        }
        let label = found.unwrap_or_else(|| {
            let c = representatives.len() as u32;
            representatives.push(*p);
            grid.entry(k).or_default().push(c);
            c
        });
        labels.push(label);
    }
    labels
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn welds_a_seam_and_keeps_maps() {
        // two triangles sharing an edge, but with the shared vertices duplicated
        let p = vec![
            Vec3::ZERO,
            Vec3::X,
            Vec3::Y,
            Vec3::X,
            Vec3::new(1.0, 1.0, 0.0),
            Vec3::new(0.0, 1.0, 1e-9),
        ];
        let w = WeldedMesh::with_default_tolerance(&p, &[[0, 1, 2], [3, 4, 5]]).unwrap();
        assert_eq!(w.mesh().vertex_count(), 4);
        assert_eq!(w.to_welded(), &[0, 1, 2, 1, 3, 2]);
        assert_eq!(w.to_input(), &[0, 1, 2, 4]);
        let mut out = vec![Vec3::ZERO; 6];
        w.scatter(w.mesh().positions(), &mut out);
        assert_eq!(out[3], out[1]);
        assert_eq!(w.mesh().diagnose().boundary_edges, 4);
    }

    #[test]
    fn zero_tolerance_merges_only_identical() {
        let p = vec![
            Vec3::ZERO,
            Vec3::X,
            Vec3::Y,
            Vec3::new(0.0, 1.0, 1e-7),
            Vec3::new(-0.0, 0.0, 0.0),
        ];
        let w = WeldedMesh::new(&p, &[[0, 1, 2], [4, 1, 3]], 0.0).unwrap();
        assert_eq!(w.to_welded(), &[0, 1, 2, 3, 0]);
    }
}
