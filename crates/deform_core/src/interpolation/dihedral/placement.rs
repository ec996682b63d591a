//! Step 6 of a blend: each connected component placed rigidly, its centroid at the blend of the
//! poses' centroids and its mean rotation (the anchor's rotation times the area-weighted mean of
//! the other triangles' rotation vectors relative to it) at the blend of the poses' mean
//! rotations.

use glam::{DMat3, DQuat, DVec3};

use super::hinges::breadth_first;
use super::{frame_matrix, world_frame};
use crate::mesh::TriMesh;

/// Where each vertex component goes: per pose, its centroid and mean rotation from the
/// reference, so a blend is placed at the blend of those (see [`Placement::place`]).
#[derive(Debug)]
pub(super) struct Placement {
    /// Vertex components (CSR).
    pub(super) offsets: Vec<usize>,
    pub(super) vertices: Vec<u32>,
    /// Their triangles (CSR).
    pub(super) triangle_offsets: Vec<usize>,
    pub(super) triangles: Vec<u32>,
    /// Reference triangle areas.
    pub(super) areas: Vec<f64>,
    /// Breadth-first order over the hinge graph from each anchor, and each triangle's parent
    /// (`u32::MAX` for the anchors).
    pub(super) order: Vec<u32>,
    pub(super) parent: Vec<u32>,
    /// `#C × K`: centroids, the rotation vector of the component's anchor (unwrapped over the
    /// mesh from its least-rotating triangle), and the area-weighted mean of the other
    /// triangles' rotation vectors relative to the anchor (unwrapped from it).
    pub(super) centroids: Vec<DVec3>,
    pub(super) anchor_logs: Vec<DVec3>,
    pub(super) mean_logs: Vec<DVec3>,
}

impl Placement {
    /// `reference_frames`: the reference pose's frames as the frame system's rows (`3 #F`).
    pub(super) fn new(
        mesh: &TriMesh,
        poses: &[Vec<DVec3>],
        reference: usize,
        reference_frames: &[[f64; 3]],
        adjacency: &[Vec<u32>],
        anchors: &[u32],
    ) -> Self {
        let (labels, c_count) = mesh.connected_components();
        let triangles = mesh.triangles();
        let csr = |count: usize, items: &mut dyn Iterator<Item = (usize, u32)>| {
            let items: Vec<(usize, u32)> = items.collect();
            let mut offsets = vec![0usize; count + 1];
            for &(c, _) in &items {
                offsets[c + 1] += 1;
            }
            for c in 0..count {
                offsets[c + 1] += offsets[c];
            }
            let mut fill = offsets.clone();
            let mut out = vec![0u32; items.len()];
            for (c, x) in items {
                out[fill[c]] = x;
                fill[c] += 1;
            }
            (offsets, out)
        };
        let (offsets, vertices) = csr(
            c_count,
            &mut labels
                .iter()
                .enumerate()
                .map(|(v, &c)| (c as usize, v as u32)),
        );
        let (triangle_offsets, component_triangles) = csr(
            c_count,
            &mut triangles
                .iter()
                .enumerate()
                .map(|(t, tri)| (labels[tri[0] as usize] as usize, t as u32)),
        );
        let (order, parent) = breadth_first(adjacency, anchors);
        let frames = |p: &[DVec3]| -> Vec<DMat3> {
            triangles
                .iter()
                .map(|t| world_frame(t.map(|v| p[v as usize])))
                .collect()
        };
        let areas = triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|v| poses[reference][v as usize]);
                0.5 * (b - a).cross(c - a).length()
            })
            .collect();
        let mut placement = Self {
            offsets,
            vertices,
            triangle_offsets,
            triangles: component_triangles,
            areas,
            order,
            parent,
            centroids: Vec::new(),
            anchor_logs: Vec::new(),
            mean_logs: Vec::new(),
        };
        let k_count = poses.len();
        let mut relative = vec![DVec3::ZERO; triangles.len()];
        let mut anchor_of = vec![u32::MAX; triangles.len()];
        for &t in &placement.order {
            let p = placement.parent[t as usize];
            anchor_of[t as usize] = if p == u32::MAX {
                t
            } else {
                anchor_of[p as usize]
            };
        }
        let mut stats = vec![(DVec3::ZERO, DVec3::ZERO, DVec3::ZERO); c_count * k_count];
        for (k, p) in poses.iter().enumerate() {
            let frames = frames(p);
            let absolute: Vec<DVec3> = frames
                .iter()
                .enumerate()
                .map(|(t, f)| rotation_log(*f * frame_matrix(reference_frames, t).transpose()))
                .collect();
            let absolute = crate::interpolation::unwrap_rotations(&absolute, adjacency);
            placement.relative_logs(reference_frames, |t| frames[t], &mut relative);
            for c in 0..c_count {
                let vs = &placement.vertices[placement.offsets[c]..placement.offsets[c + 1]];
                let centroid = vs.iter().map(|&v| p[v as usize]).sum::<DVec3>() / vs.len() as f64;
                let ts = &placement.triangles
                    [placement.triangle_offsets[c]..placement.triangle_offsets[c + 1]];
                let anchor = ts
                    .first()
                    .map_or(DVec3::ZERO, |&t| absolute[anchor_of[t as usize] as usize]);
                stats[c * k_count + k] = (centroid, anchor, placement.mean_log(c, &relative));
            }
        }
        placement.centroids = stats.iter().map(|s| s.0).collect();
        placement.anchor_logs = stats.iter().map(|s| s.1).collect();
        placement.mean_logs = stats.iter().map(|s| s.2).collect();
        placement
    }

    /// Each triangle's rotation from the reference (`frame(t)` its current frame, a rotation;
    /// `reference_frames` the reference's, as the frame system's rows) relative to its anchor's, as a rotation vector unwrapped from the anchor outwards.
    pub(super) fn relative_logs(
        &self,
        reference_frames: &[[f64; 3]],
        frame: impl Fn(usize) -> DMat3,
        out: &mut [DVec3],
    ) {
        let mut base = DMat3::IDENTITY;
        for &t in &self.order {
            let t = t as usize;
            let rotation = frame(t) * frame_matrix(reference_frames, t).transpose();
            let p = self.parent[t];
            if p == u32::MAX {
                base = rotation.transpose();
                out[t] = DVec3::ZERO;
            } else {
                out[t] = crate::interpolation::closest_equivalent(
                    rotation_log(base * rotation),
                    out[p as usize],
                );
            }
        }
    }

    /// The area-weighted mean of `logs` over component `c`'s triangles.
    pub(super) fn mean_log(&self, c: usize, logs: &[DVec3]) -> DVec3 {
        let ts = &self.triangles[self.triangle_offsets[c]..self.triangle_offsets[c + 1]];
        let (sum, area) = ts.iter().fold((DVec3::ZERO, 0.0), |(s, a), &t| {
            let w = self.areas[t as usize];
            (s + logs[t as usize] * w, a + w)
        });
        if area > 0.0 { sum / area } else { DVec3::ZERO }
    }

    /// Moves each component of `shape` rigidly into `out`: its centroid to the blend of the
    /// poses' centroids, and its mean rotation to the blend of theirs. `logs`: the shape's
    /// [`Self::relative_logs`], whose anchors keep their reference frames.
    ///
    /// A component's mean rotation is `exp(a) exp(m)`, `a` its anchor's rotation and `m` the mean
    /// of the others' relative to the anchor; blending `a` and `m` separately places a pose that
    /// the weights select exactly where it was, while the anchor's own wobble cancels (to first
    /// order) between `a` and `m`.
    pub(super) fn place(
        &self,
        weights: &[f64],
        reference: usize,
        shape: &[DVec3],
        logs: &[DVec3],
        out: &mut [DVec3],
    ) {
        let k_count = weights.len();
        for c in 0..self.offsets.len() - 1 {
            let vs = &self.vertices[self.offsets[c]..self.offsets[c + 1]];
            let c_shape = vs.iter().map(|&v| shape[v as usize]).sum::<DVec3>() / vs.len() as f64;
            let base = self.centroids[c * k_count + reference];
            let mut centroid = base;
            let (mut anchor, mut mean) = (DVec3::ZERO, DVec3::ZERO);
            for (k, w) in weights.iter().enumerate() {
                let i = c * k_count + k;
                centroid += (self.centroids[i] - base) * *w;
                anchor += self.anchor_logs[i] * *w;
                mean += self.mean_logs[i] * *w;
            }
            let rotation = DMat3::from_quat(
                DQuat::from_scaled_axis(anchor)
                    * DQuat::from_scaled_axis(mean)
                    * DQuat::from_scaled_axis(-self.mean_log(c, logs)),
            );
            for &v in vs {
                out[v as usize] = rotation * (shape[v as usize] - c_shape) + centroid;
            }
        }
    }
}

/// The rotation vector of `r`, of length at most π.
pub(super) fn rotation_log(r: DMat3) -> DVec3 {
    let q = DQuat::from_mat3(&r).normalize();
    let q = if q.w < 0.0 { -q } else { q };
    q.to_scaled_axis()
}
