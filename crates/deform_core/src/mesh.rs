//! Triangle meshes: storage, validation and connectivity.
//!
//! [`TriMesh`] is an indexed triangle mesh (`positions`: #V, `triangles`: #F) whose construction
//! rejects what no algorithm can use (an index out of range, a non-finite coordinate) with a typed
//! [`MeshError`], and whose [`TriMesh::diagnose`] reports what some algorithms can live with and
//! others cannot (degenerate triangles, non-manifold edges and vertices, boundaries, components),
//! each problem naming the element.

use glam::{DVec3, Vec3};
use thiserror::Error;

/// A problem that makes a mesh unusable, found when it is built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MeshError {
    /// The mesh has no vertex.
    #[error("the mesh has no vertices")]
    NoVertices,
    /// The mesh has no triangle.
    #[error("the mesh has no triangles")]
    NoTriangles,
    /// A vertex coordinate is NaN or infinite.
    #[error("vertex {vertex} has a non-finite coordinate {position:?}")]
    NonFinitePosition {
        /// Index of the vertex.
        vertex: usize,
        /// Its coordinates.
        position: [f32; 3],
    },
    /// A triangle refers to a vertex that does not exist.
    #[error(
        "triangle {triangle} refers to vertex {index}, but the mesh has {vertex_count} vertices"
    )]
    IndexOutOfRange {
        /// Index of the triangle.
        triangle: usize,
        /// The offending vertex index.
        index: u32,
        /// Number of vertices in the mesh.
        vertex_count: usize,
    },
    /// A replacement position buffer has the wrong length.
    #[error("expected {expected} positions, got {found}")]
    PositionCountMismatch {
        /// The mesh's vertex count.
        expected: usize,
        /// The length given.
        found: usize,
    },
    /// The mesh has more vertices than a `u32` index can address.
    #[error("the mesh has {0} vertices, more than 32-bit indices can address")]
    TooManyVertices(usize),
}

/// An indexed triangle mesh, checked on construction.
///
/// Invariants: at least one vertex and one triangle, every coordinate finite, every index in range.
/// Triangles keep their input order and orientation.
#[derive(Debug, Clone, PartialEq)]
pub struct TriMesh {
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
}

impl TriMesh {
    /// Builds a mesh from `positions` (#V) and `triangles` (#F, counter-clockwise seen from outside).
    pub fn new(positions: Vec<Vec3>, triangles: Vec<[u32; 3]>) -> Result<Self, MeshError> {
        if positions.is_empty() {
            return Err(MeshError::NoVertices);
        }
        if positions.len() > u32::MAX as usize {
            return Err(MeshError::TooManyVertices(positions.len()));
        }
        if triangles.is_empty() {
            return Err(MeshError::NoTriangles);
        }
        if let Some((vertex, p)) = positions.iter().enumerate().find(|(_, p)| !p.is_finite()) {
            return Err(MeshError::NonFinitePosition {
                vertex,
                position: p.to_array(),
            });
        }
        let n = positions.len();
        for (triangle, t) in triangles.iter().enumerate() {
            if let Some(&index) = t.iter().find(|&&i| i as usize >= n) {
                return Err(MeshError::IndexOutOfRange {
                    triangle,
                    index,
                    vertex_count: n,
                });
            }
        }
        Ok(Self {
            positions,
            triangles,
        })
    }

    /// Vertex positions, #V.
    pub fn positions(&self) -> &[Vec3] {
        &self.positions
    }

    /// Triangles, #F, as vertex index triples.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Replaces the positions, keeping the connectivity. `positions`: #V.
    pub fn set_positions(&mut self, positions: &[Vec3]) -> Result<(), MeshError> {
        if positions.len() != self.positions.len() {
            return Err(MeshError::PositionCountMismatch {
                expected: self.positions.len(),
                found: positions.len(),
            });
        }
        if let Some((vertex, p)) = positions.iter().enumerate().find(|(_, p)| !p.is_finite()) {
            return Err(MeshError::NonFinitePosition {
                vertex,
                position: p.to_array(),
            });
        }
        self.positions.copy_from_slice(positions);
        Ok(())
    }

    /// Axis-aligned bounding box `(min, max)`.
    pub fn bounding_box(&self) -> (Vec3, Vec3) {
        bounding_box(&self.positions)
    }

    /// Length of the bounding box diagonal, computed in `f64` (as [`Self::bounding_box_diagonal_f64`])
    /// and rounded: finite for any coordinates up to about 10³⁸.
    pub fn bounding_box_diagonal(&self) -> f32 {
        self.bounding_box_diagonal_f64() as f32
    }

    /// Length of the bounding box diagonal in `f64`: finite for every finite mesh, where the same
    /// in `f32` overflows for coordinates past about 10¹⁹.
    pub fn bounding_box_diagonal_f64(&self) -> f64 {
        let (lo, hi) = self.bounding_box();
        (hi.as_dvec3() - lo.as_dvec3()).length()
    }

    /// The mean length of the mesh's edges (in `f64`); 0 for a mesh without edges.
    pub fn mean_edge_length(&self) -> f64 {
        let edges = self.edges();
        let p = &self.positions;
        let total: f64 = edges
            .iter()
            .map(|e| {
                p[e[0] as usize]
                    .as_dvec3()
                    .distance(p[e[1] as usize].as_dvec3())
            })
            .sum();
        total / edges.len().max(1) as f64
    }

    /// Positions in double precision.
    pub fn positions_f64(&self) -> Vec<DVec3> {
        self.positions.iter().map(|p| p.as_dvec3()).collect()
    }

    /// Area of triangle `t`, in double precision.
    pub fn triangle_area(&self, t: usize) -> f64 {
        let [a, b, c] = self.triangles[t].map(|i| self.positions[i as usize].as_dvec3());
        0.5 * (b - a).cross(c - a).length()
    }

    /// Per-triangle unit normals (zero for a degenerate triangle), #F.
    pub fn triangle_normals(&self) -> Vec<Vec3> {
        triangle_normals(&self.positions, &self.triangles)
    }

    /// Area-weighted per-vertex unit normals, #V (zero for a vertex in no proper triangle).
    pub fn vertex_normals(&self) -> Vec<Vec3> {
        vertex_normals(&self.positions, &self.triangles)
    }

    /// Sorted, deduplicated undirected edges `(i, j)` with `i < j`.
    pub fn edges(&self) -> Vec<[u32; 2]> {
        let mut edges: Vec<[u32; 2]> = self
            .triangles
            .iter()
            .flat_map(|t| (0..3).map(move |k| sorted_edge(t[k], t[(k + 1) % 3])))
            .filter(|e| e[0] != e[1])
            .collect();
        edges.sort_unstable();
        edges.dedup();
        edges
    }

    /// Vertex one-rings: for each vertex, its distinct neighbours in increasing order.
    pub fn one_rings(&self) -> Adjacency {
        let mut pairs: Vec<(u32, u32)> = Vec::with_capacity(self.triangles.len() * 6);
        for t in &self.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                if a != b {
                    pairs.push((a, b));
                    pairs.push((b, a));
                }
            }
        }
        Adjacency::from_pairs(self.vertex_count(), pairs)
    }

    /// Vertex-to-triangle incidence: for each vertex, the triangles that use it.
    pub fn vertex_triangles(&self) -> Adjacency {
        let mut pairs = Vec::with_capacity(self.triangles.len() * 3);
        for (f, t) in self.triangles.iter().enumerate() {
            for &v in t {
                pairs.push((v, f as u32));
            }
        }
        Adjacency::from_pairs(self.vertex_count(), pairs)
    }

    /// Edge-to-triangle incidence: for each undirected edge, the triangles containing it.
    /// Triangles with a repeated index are left out.
    pub fn edge_triangles(&self) -> EdgeTriangles {
        let mut incidences: Vec<([u32; 2], u32)> = Vec::with_capacity(self.triangles.len() * 3);
        for (f, t) in self.triangles.iter().enumerate() {
            if has_repeated_index(t) {
                continue;
            }
            for k in 0..3 {
                incidences.push((sorted_edge(t[k], t[(k + 1) % 3]), f as u32));
            }
        }
        incidences.sort_unstable();
        let mut edges = Vec::new();
        let mut offsets = vec![0u32];
        let mut triangles = Vec::with_capacity(incidences.len());
        for (e, f) in incidences {
            if edges.last() != Some(&e) {
                if !edges.is_empty() {
                    offsets.push(triangles.len() as u32);
                }
                edges.push(e);
            }
            triangles.push(f);
        }
        offsets.push(triangles.len() as u32);
        if edges.is_empty() {
            offsets = vec![0];
        }
        EdgeTriangles {
            edges,
            offsets,
            triangles,
        }
    }

    /// Connected components through shared vertices: a component label per vertex (#V) and the
    /// number of components. A vertex used by no triangle is a component of its own.
    pub fn connected_components(&self) -> (Vec<u32>, usize) {
        let mut uf = UnionFind::new(self.vertex_count());
        for t in &self.triangles {
            uf.union(t[0] as usize, t[1] as usize);
            uf.union(t[0] as usize, t[2] as usize);
        }
        uf.labels()
    }

    /// Finds the problems that some algorithms cannot accept. Cheap: O(#F log #F).
    pub fn diagnose(&self) -> MeshDiagnostics {
        let diag = self.bounding_box_diagonal_f64();
        let mut degenerate = Vec::new();
        for (f, t) in self.triangles.iter().enumerate() {
            if has_repeated_index(t) {
                degenerate.push(DegenerateTriangle {
                    triangle: f,
                    kind: DegeneracyKind::RepeatedIndex,
                });
            } else if is_degenerate_triangle(self, f, diag) {
                degenerate.push(DegenerateTriangle {
                    triangle: f,
                    kind: DegeneracyKind::ZeroArea,
                });
            }
        }
        let et = self.edge_triangles();
        let mut non_manifold_edges = Vec::new();
        let mut boundary_edges = 0;
        for (k, e) in et.edges.iter().enumerate() {
            match et.triangles_of(k).len() {
                1 => boundary_edges += 1,
                2 => {}
                _ => non_manifold_edges.push(*e),
            }
        }
        let (_, component_count) = self.connected_components();
        let mut used = vec![false; self.vertex_count()];
        for t in &self.triangles {
            for &v in t {
                used[v as usize] = true;
            }
        }
        let unreferenced_vertices: Vec<u32> = (0..self.vertex_count() as u32)
            .filter(|&v| !used[v as usize])
            .collect();
        let non_manifold_vertices = self.non_manifold_vertices(&used);
        MeshDiagnostics {
            degenerate_triangles: degenerate,
            non_manifold_edges,
            non_manifold_vertices,
            unreferenced_vertices,
            boundary_edges,
            component_count,
        }
    }

    /// Vertices whose incident triangles do not form a single fan (a "bow tie"), found by counting
    /// the groups of triangles around each vertex connected through shared edges.
    fn non_manifold_vertices(&self, used: &[bool]) -> Vec<u32> {
        let vt = self.vertex_triangles();
        let mut out = Vec::new();
        let mut local: Vec<(u32, u32, usize)> = Vec::new();
        for v in 0..self.vertex_count() {
            if !used[v] {
                continue;
            }
            let tris = vt.neighbours(v);
            if tris.len() < 2 {
                continue;
            }
            // each incident triangle has two other corners: link them as edges of the link graph
            local.clear();
            for (slot, &f) in tris.iter().enumerate() {
                let t = self.triangles[f as usize];
                let others: Vec<u32> = t.iter().copied().filter(|&w| w as usize != v).collect();
                if others.len() != 2 {
                    continue;
                }
                local.push((others[0], others[1], slot));
            }
            let mut uf = UnionFind::new(tris.len());
            let mut by_corner: Vec<(u32, usize)> = local
                .iter()
                .flat_map(|&(a, b, s)| [(a, s), (b, s)])
                .collect();
            by_corner.sort_unstable();
            for w in by_corner.windows(2) {
                if w[0].0 == w[1].0 {
                    uf.union(w[0].1, w[1].1);
                }
            }
            let present: Vec<usize> = local.iter().map(|l| l.2).collect();
            let mut roots: Vec<usize> = present.iter().map(|&s| uf.find(s)).collect();
            roots.sort_unstable();
            roots.dedup();
            if roots.len() > 1 {
                out.push(v as u32);
            }
        }
        out
    }
}

/// Whether triangle `f` has (numerically) zero area: twice its area is below `1e-12` of its
/// longest edge squared, or below `1e-14` of the squared bounding box diagonal `diag`.
pub(crate) fn is_degenerate_triangle(mesh: &TriMesh, f: usize, diag: f64) -> bool {
    let [a, b, c] = mesh.triangles[f].map(|i| mesh.positions[i as usize].as_dvec3());
    let double_area = (b - a).cross(c - a).length();
    let longest = (b - a)
        .length_squared()
        .max((c - b).length_squared())
        .max((a - c).length_squared());
    double_area <= 1e-12 * longest || double_area <= 1e-14 * diag * diag
}

/// What [`TriMesh::diagnose`] found. An empty report means a clean manifold mesh (possibly with
/// boundary and several components, which are reported as counts).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MeshDiagnostics {
    /// Triangles with a repeated index or zero area.
    pub degenerate_triangles: Vec<DegenerateTriangle>,
    /// Edges shared by more than two triangles.
    pub non_manifold_edges: Vec<[u32; 2]>,
    /// Vertices where two or more fans of triangles meet only at the vertex.
    pub non_manifold_vertices: Vec<u32>,
    /// Vertices used by no triangle.
    pub unreferenced_vertices: Vec<u32>,
    /// Number of edges with a single incident triangle.
    pub boundary_edges: usize,
    /// Number of connected components (an unreferenced vertex counts as one).
    pub component_count: usize,
}

impl MeshDiagnostics {
    /// True when no triangle is degenerate and every edge and vertex is manifold.
    pub fn is_clean_manifold(&self) -> bool {
        self.degenerate_triangles.is_empty()
            && self.non_manifold_edges.is_empty()
            && self.non_manifold_vertices.is_empty()
    }

    /// True when the mesh also has no boundary.
    pub fn is_closed_manifold(&self) -> bool {
        self.is_clean_manifold() && self.boundary_edges == 0
    }
}

/// A degenerate triangle found by [`TriMesh::diagnose`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DegenerateTriangle {
    /// Index of the triangle.
    pub triangle: usize,
    /// What is wrong with it.
    pub kind: DegeneracyKind,
}

/// Why a triangle is degenerate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DegeneracyKind {
    /// Two of its corners are the same vertex.
    RepeatedIndex,
    /// Its corners are (numerically) collinear or coincident.
    ZeroArea,
}

/// A compressed adjacency list (CSR): for each of `n` items, a slice of `u32` neighbours.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Adjacency {
    offsets: Vec<u32>,
    items: Vec<u32>,
}

impl Adjacency {
    /// Builds from `(owner, item)` pairs; items are sorted and deduplicated per owner.
    pub(crate) fn from_pairs(n: usize, mut pairs: Vec<(u32, u32)>) -> Self {
        pairs.sort_unstable();
        pairs.dedup();
        let mut offsets = vec![0u32; n + 1];
        for &(a, _) in &pairs {
            offsets[a as usize + 1] += 1;
        }
        for i in 0..n {
            offsets[i + 1] += offsets[i];
        }
        let items = pairs.into_iter().map(|(_, b)| b).collect();
        Self { offsets, items }
    }

    /// Number of owners.
    pub fn len(&self) -> usize {
        self.offsets.len() - 1
    }

    /// True when there is no owner.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The items of owner `i`.
    pub fn neighbours(&self, i: usize) -> &[u32] {
        &self.items[self.offsets[i] as usize..self.offsets[i + 1] as usize]
    }
}

/// Undirected edges and the triangles incident to each (see [`TriMesh::edge_triangles`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EdgeTriangles {
    /// Sorted edges `(i, j)`, `i < j`.
    pub edges: Vec<[u32; 2]>,
    offsets: Vec<u32>,
    triangles: Vec<u32>,
}

impl EdgeTriangles {
    /// The triangles incident to edge `k` (an index into `edges`).
    pub fn triangles_of(&self, k: usize) -> &[u32] {
        &self.triangles[self.offsets[k] as usize..self.offsets[k + 1] as usize]
    }

    /// Index of edge `(a, b)` in `edges`, in either order.
    pub fn find(&self, a: u32, b: u32) -> Option<usize> {
        self.edges.binary_search(&sorted_edge(a, b)).ok()
    }
}

pub(crate) fn has_repeated_index(t: &[u32; 3]) -> bool {
    t[0] == t[1] || t[1] == t[2] || t[0] == t[2]
}

pub(crate) fn sorted_edge(a: u32, b: u32) -> [u32; 2] {
    if a < b { [a, b] } else { [b, a] }
}

/// Axis-aligned bounding box of `points`; `(0, 0)` when empty.
pub fn bounding_box(points: &[Vec3]) -> (Vec3, Vec3) {
    if points.is_empty() {
        return (Vec3::ZERO, Vec3::ZERO);
    }
    points.iter().fold(
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
        |(lo, hi), p| (lo.min(*p), hi.max(*p)),
    )
}

/// Per-triangle unit normals of `triangles` over `positions` (zero for a degenerate triangle).
pub fn triangle_normals(positions: &[Vec3], triangles: &[[u32; 3]]) -> Vec<Vec3> {
    triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| positions[i as usize]);
            (b - a).cross(c - a).normalize_or_zero()
        })
        .collect()
}

/// Area-weighted per-vertex unit normals, #V.
pub fn vertex_normals(positions: &[Vec3], triangles: &[[u32; 3]]) -> Vec<Vec3> {
    let mut normals = Vec::new();
    vertex_normals_into(positions, triangles, &mut normals);
    normals
}

/// [`vertex_normals`] into `normals` (resized to #V), allocating nothing once it has the size.
pub fn vertex_normals_into(positions: &[Vec3], triangles: &[[u32; 3]], normals: &mut Vec<Vec3>) {
    normals.clear();
    normals.resize(positions.len(), Vec3::ZERO);
    for t in triangles {
        let [a, b, c] = t.map(|i| positions[i as usize]);
        let n = (b - a).cross(c - a);
        for &i in t {
            normals[i as usize] += n;
        }
    }
    for n in normals.iter_mut() {
        *n = n.normalize_or_zero();
    }
}

/// Disjoint sets with path halving and union by size.
pub(crate) struct UnionFind {
    parent: Vec<u32>,
    size: Vec<u32>,
}

impl UnionFind {
    pub(crate) fn new(n: usize) -> Self {
        Self {
            parent: (0..n as u32).collect(),
            size: vec![1; n],
        }
    }

    pub(crate) fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] as usize != x {
            let p = self.parent[x] as usize;
            self.parent[x] = self.parent[p];
            x = p;
        }
        x
    }

    pub(crate) fn union(&mut self, a: usize, b: usize) {
        let (mut a, mut b) = (self.find(a), self.find(b));
        if a == b {
            return;
        }
        if self.size[a] < self.size[b] {
            std::mem::swap(&mut a, &mut b);
        }
        self.parent[b] = a as u32;
        self.size[a] += self.size[b];
    }

    /// Dense labels `0..count` in order of first appearance, and the count.
    pub(crate) fn labels(&mut self) -> (Vec<u32>, usize) {
        let n = self.parent.len();
        let mut label_of_root = vec![u32::MAX; n];
        let mut labels = vec![0u32; n];
        let mut count = 0u32;
        for v in 0..n {
            let r = self.find(v);
            if label_of_root[r] == u32::MAX {
                label_of_root[r] = count;
                count += 1;
            }
            labels[v] = label_of_root[r];
        }
        (labels, count as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad() -> TriMesh {
        TriMesh::new(
            vec![Vec3::ZERO, Vec3::X, Vec3::new(1.0, 1.0, 0.0), Vec3::Y],
            vec![[0, 1, 2], [0, 2, 3]],
        )
        .unwrap()
    }

    #[test]
    fn construction_errors_name_the_element() {
        let e = TriMesh::new(vec![Vec3::ZERO, Vec3::X, Vec3::Y], vec![[0, 1, 3]]).unwrap_err();
        assert_eq!(
            e,
            MeshError::IndexOutOfRange {
                triangle: 0,
                index: 3,
                vertex_count: 3
            }
        );
        let e = TriMesh::new(
            vec![Vec3::ZERO, Vec3::new(f32::NAN, 0.0, 0.0), Vec3::Y],
            vec![[0, 1, 2]],
        )
        .unwrap_err();
        assert!(matches!(e, MeshError::NonFinitePosition { vertex: 1, .. }));
        assert_eq!(
            TriMesh::new(vec![], vec![]).unwrap_err(),
            MeshError::NoVertices
        );
        assert_eq!(
            TriMesh::new(vec![Vec3::ZERO], vec![]).unwrap_err(),
            MeshError::NoTriangles
        );
    }

    #[test]
    fn diagnose_finds_degenerate_and_non_manifold() {
        let m = quad();
        let d = m.diagnose();
        assert!(d.is_clean_manifold());
        assert_eq!(d.boundary_edges, 4);
        assert_eq!(d.component_count, 1);

        // three triangles on one edge, one with a repeated index, one collinear
        let m = TriMesh::new(
            vec![
                Vec3::ZERO,
                Vec3::X,
                Vec3::Y,
                Vec3::Z,
                -Vec3::Y,
                Vec3::new(2.0, 0.0, 0.0),
            ],
            vec![[0, 1, 2], [1, 0, 3], [0, 1, 4], [0, 0, 2], [0, 1, 5]],
        )
        .unwrap();
        let d = m.diagnose();
        assert_eq!(d.non_manifold_edges, vec![[0, 1]]);
        assert_eq!(
            d.degenerate_triangles,
            vec![
                DegenerateTriangle {
                    triangle: 3,
                    kind: DegeneracyKind::RepeatedIndex
                },
                DegenerateTriangle {
                    triangle: 4,
                    kind: DegeneracyKind::ZeroArea
                }
            ]
        );
    }

    #[test]
    fn bow_tie_vertex_is_non_manifold() {
        let m = TriMesh::new(
            vec![Vec3::ZERO, Vec3::X, Vec3::Y, -Vec3::X, -Vec3::Y],
            vec![[0, 1, 2], [0, 3, 4]],
        )
        .unwrap();
        assert_eq!(m.diagnose().non_manifold_vertices, vec![0]);
        assert!(quad().diagnose().non_manifold_vertices.is_empty());
    }

    #[test]
    fn adjacency() {
        let m = quad();
        let r = m.one_rings();
        assert_eq!(r.neighbours(0), &[1, 2, 3]);
        assert_eq!(r.neighbours(1), &[0, 2]);
        let et = m.edge_triangles();
        assert_eq!(et.triangles_of(et.find(2, 0).unwrap()), &[0, 1]);
        assert_eq!(m.edges().len(), 5);
    }
}
