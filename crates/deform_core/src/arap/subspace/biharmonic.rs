//! Computed weights for a mesh without a skin: biharmonic weight functions, each 1 on its own
//! anchor region or sample vertex and 0 on every other, smooth in between (the minimizer of the
//! Laplacian energy `wᵀ L M⁻¹ L w`, one sparse factorization and `m` back-substitutions).

use std::sync::Arc;

use glam::DVec3;

use super::check_function_count;
use super::error::SubspaceError;
use super::weights::{Subspace, keep_largest};
use crate::TriMesh;
use crate::arap::Handle;
use crate::linalg::{CholeskyFactor, Parallelism, SymbolicCholesky, SymmetricPattern};
use crate::mesh::{UnionFind, has_repeated_index, is_degenerate_triangle};
use crate::operators::{CotangentPolicy, MassKind, cotangent_weights, mass_matrix};

/// How [`Subspace::biharmonic`] places its weight functions.
#[derive(Debug, Clone, PartialEq)]
pub struct BiharmonicDesign {
    /// Number of weight functions `m` (1 to [`MAX_FUNCTIONS`](super::MAX_FUNCTIONS)): one per
    /// anchor region, the rest at sample vertices spread over the mesh (farthest-point sampling).
    pub functions: usize,
    /// Regions that get a weight function of their own, 1 on every vertex of the region: the
    /// handles' regions ([`anchor_regions`]), so that a handle moved rigidly is held by one
    /// transform exactly. May be empty.
    pub anchors: Vec<Vec<u32>>,
    /// Most weights kept per vertex (the largest; 0 keeps them all). Four is what a GPU skin
    /// plays; the default, 8, keeps the subspace smooth and the precomputation fast.
    pub max_influences: usize,
}

impl Default for BiharmonicDesign {
    fn default() -> Self {
        Self {
            functions: 32,
            anchors: Vec::new(),
            max_influences: 8,
        }
    }
}

/// The connected regions (through mesh edges) of each handle's vertices, in handle order: the
/// anchors of a [`BiharmonicDesign`] for those handles. A handle on both ends of a bar gives two.
pub fn anchor_regions(mesh: &TriMesh, handles: &[Handle]) -> Vec<Vec<u32>> {
    let n = mesh.vertex_count();
    let mut owner = vec![u32::MAX; n];
    for (h, handle) in handles.iter().enumerate() {
        for &v in handle.vertices.iter().filter(|&&v| (v as usize) < n) {
            owner[v as usize] = h as u32;
        }
    }
    let mut uf = UnionFind::new(n);
    for t in mesh.triangles() {
        for k in 0..3 {
            let (a, b) = (t[k] as usize, t[(k + 1) % 3] as usize);
            if owner[a] != u32::MAX && owner[a] == owner[b] {
                uf.union(a, b);
            }
        }
    }
    let mut regions: Vec<Vec<u32>> = Vec::new();
    let mut region_of_root = vec![u32::MAX; n];
    for handle in handles {
        for &v in handle.vertices.iter().filter(|&&v| (v as usize) < n) {
            let root = uf.find(v as usize);
            if region_of_root[root] == u32::MAX {
                region_of_root[root] = regions.len() as u32;
                regions.push(Vec::new());
            }
            regions[region_of_root[root] as usize].push(v);
        }
    }
    regions
}

/// The mesh as the weights' system reads it.
struct Geometry {
    /// Per vertex, its Laplacian row: `(self, L_vv)` first, then `(j, L_vj)`.
    rows: Vec<Vec<(u32, f64)>>,
    mass: Vec<f64>,
    /// Component label per vertex (through non-degenerate triangles).
    component: Vec<u32>,
    component_count: usize,
}

impl Geometry {
    fn new(mesh: &TriMesh) -> Self {
        let n = mesh.vertex_count();
        let weights = cotangent_weights(mesh, CotangentPolicy::Unclamped);
        let mass = mass_matrix(mesh, MassKind::Barycentric);
        let diag = mesh.bounding_box_diagonal() as f64;
        let mut rows: Vec<Vec<(u32, f64)>> = (0..n).map(|v| vec![(v as u32, 0.0)]).collect();
        let mut uf = UnionFind::new(n);
        for (f, (t, w)) in mesh.triangles().iter().zip(&weights).enumerate() {
            if has_repeated_index(t) || is_degenerate_triangle(mesh, f, diag) {
                continue;
            }
            uf.union(t[0] as usize, t[1] as usize);
            uf.union(t[0] as usize, t[2] as usize);
            for k in 0..3 {
                let (i, j) = (t[(k + 1) % 3], t[(k + 2) % 3]);
                for (a, b) in [(i, j), (j, i)] {
                    let row = &mut rows[a as usize];
                    row[0].1 += w[k];
                    row.push((b, -w[k]));
                }
            }
        }
        for row in &mut rows {
            merge_row(row);
        }
        let (component, component_count) = uf.labels();
        Self {
            rows,
            mass,
            component,
            component_count,
        }
    }

    fn active(&self, v: usize) -> bool {
        self.mass[v] > 0.0
    }
}

/// Sums the repeated columns of a row, keeping its first entry (the diagonal) first.
fn merge_row(row: &mut Vec<(u32, f64)>) {
    row[1..].sort_unstable_by_key(|e| e.0);
    let mut out = 1;
    for k in 1..row.len() {
        if out > 1 && row[out - 1].0 == row[k].0 {
            row[out - 1].1 += row[k].1;
        } else {
            row[out] = row[k];
            out += 1;
        }
    }
    row.truncate(out);
}

impl Subspace {
    /// Biharmonic weights on `mesh` (its positions are the rest shape): function `j < anchors`
    /// is 1 on anchor region `j`, the others 1 at sample vertices spread by farthest-point
    /// sampling (a connected component without an anchor gets a sample first), each 0 at every
    /// other function's region or sample. They sum to 1 at every vertex (linear blend skinning).
    /// Vertices in no proper triangle get no weight (they keep their rest position).
    ///
    /// One sparse Cholesky factorization of the bilaplacian on the vertices left free, then one
    /// back-substitution per four functions.
    pub fn biharmonic(mesh: &TriMesh, design: &BiharmonicDesign) -> Result<Self, SubspaceError> {
        let m = design.functions;
        check_function_count(m)?;
        let geometry = Geometry::new(mesh);
        let mut function_of = anchor_labels(mesh.vertex_count(), &design.anchors)?;
        place_samples(mesh, &geometry, &mut function_of, design)?;
        let dense = solve_weights(&geometry, &function_of, m)?;
        let most = if design.max_influences == 0 {
            m
        } else {
            design.max_influences
        };
        let rows = (0..mesh.vertex_count()).map(|v| {
            let row = if function_of[v] != u32::MAX {
                vec![(function_of[v], 1.0)]
            } else if geometry.active(v) {
                let w = &dense[v * m..(v + 1) * m];
                (0..m as u32).map(|f| (f, w[f as usize])).collect()
            } else {
                Vec::new()
            };
            keep_largest(row, most)
        });
        Ok(Subspace::from_rows(m, rows))
    }
}

/// Per vertex, the function of the anchor region holding it (`u32::MAX`: none).
fn anchor_labels(n: usize, anchors: &[Vec<u32>]) -> Result<Vec<u32>, SubspaceError> {
    let mut function_of = vec![u32::MAX; n];
    for (region, vertices) in anchors.iter().enumerate() {
        if vertices.is_empty() || vertices.iter().any(|&v| v as usize >= n) {
            return Err(SubspaceError::BadAnchor {
                region,
                vertex_count: n,
            });
        }
        for &v in vertices {
            let f = &mut function_of[v as usize];
            if *f != u32::MAX && *f != region as u32 {
                return Err(SubspaceError::OverlappingAnchors {
                    vertex: v,
                    first: *f as usize,
                    second: region,
                });
            }
            *f = region as u32;
        }
    }
    Ok(function_of)
}

/// Adds the sample vertices of functions `anchors..functions` to `function_of`: first one per
/// connected component without an anchor, then farthest-point samples (Euclidean).
fn place_samples(
    mesh: &TriMesh,
    geometry: &Geometry,
    function_of: &mut [u32],
    design: &BiharmonicDesign,
) -> Result<(), SubspaceError> {
    let p = mesh.positions_f64();
    let n = p.len();
    let mut covered = vec![false; geometry.component_count];
    for v in (0..n).filter(|&v| function_of[v] != u32::MAX) {
        covered[geometry.component[v] as usize] = true;
    }
    let mut next = design.anchors.len() as u32;
    for v in 0..n {
        let c = geometry.component[v] as usize;
        if geometry.active(v) && !covered[c] {
            covered[c] = true;
            function_of[v] = next;
            next += 1;
        }
    }
    if next as usize > design.functions {
        return Err(SubspaceError::TooFewFunctions {
            needed: next as usize,
            requested: design.functions,
            why: "one per anchor region and per component without one",
        });
    }
    let mut distance = vec![f64::INFINITY; n];
    let held: Vec<usize> = (0..n).filter(|&v| function_of[v] != u32::MAX).collect();
    for &c in &held {
        update_distance(&p, p[c], &mut distance);
    }
    while (next as usize) < design.functions {
        let far = (0..n)
            .filter(|&v| geometry.active(v) && function_of[v] == u32::MAX)
            .max_by(|&a, &b| distance[a].total_cmp(&distance[b]));
        let Some(far) = far.filter(|&v| distance[v] > 0.0) else {
            return Err(SubspaceError::MoreFunctionsThanVertices {
                functions: design.functions,
                vertices: next as usize,
            });
        };
        function_of[far] = next;
        next += 1;
        update_distance(&p, p[far], &mut distance);
    }
    grow_samples(&p, geometry, function_of, design.anchors.len());
    Ok(())
}

/// Each sample vertex grown to the vertices within `PATCH` of the distance to its nearest other
/// function's vertex: a patch that its function holds at 1 (a flat top rather than a peak,
/// which keeps a transform from pulling a single vertex out of the surface).
fn grow_samples(p: &[DVec3], geometry: &Geometry, function_of: &mut [u32], anchors: usize) {
    let n = p.len();
    let samples: Vec<usize> = (0..n)
        .filter(|&v| function_of[v] != u32::MAX && function_of[v] as usize >= anchors)
        .collect();
    let held: Vec<usize> = (0..n).filter(|&v| function_of[v] != u32::MAX).collect();
    let radius: Vec<f64> = samples
        .iter()
        .map(|&s| {
            let nearest = held
                .iter()
                .filter(|&&h| function_of[h] != function_of[s])
                .map(|&h| p[h].distance_squared(p[s]))
                .fold(f64::INFINITY, f64::min);
            PATCH * nearest.sqrt()
        })
        .collect();
    let open: Vec<usize> = (0..n)
        .filter(|&v| function_of[v] == u32::MAX && geometry.active(v))
        .collect();
    for v in open {
        let owner = samples
            .iter()
            .zip(&radius)
            .filter(|(s, r)| {
                p[**s].distance(p[v]) < **r && geometry.component[**s] == geometry.component[v]
            })
            .min_by(|a, b| p[*a.0].distance(p[v]).total_cmp(&p[*b.0].distance(p[v])));
        if let Some((&s, _)) = owner {
            function_of[v] = function_of[s];
        }
    }
}

/// A sample's patch radius, as a share of the distance to its nearest other function.
const PATCH: f64 = 0.3;

fn update_distance(p: &[DVec3], from: DVec3, distance: &mut [f64]) {
    for (d, q) in distance.iter_mut().zip(p) {
        *d = d.min(q.distance_squared(from));
    }
}

/// The biharmonic weights, dense `n × m` row-major (rows of vertices with a function, or in no
/// proper triangle, are left at 0).
fn solve_weights(
    geometry: &Geometry,
    function_of: &[u32],
    m: usize,
) -> Result<Vec<f64>, SubspaceError> {
    let n = function_of.len();
    let mut free_index = vec![u32::MAX; n];
    let mut free: Vec<u32> = Vec::new();
    for v in (0..n).filter(|&v| function_of[v] == u32::MAX && geometry.active(v)) {
        free_index[v] = free.len() as u32;
        free.push(v as u32);
    }
    let (pattern, values, rhs) = bilaplacian(geometry, function_of, &free_index, free.len());
    let symbolic = SymbolicCholesky::new(Arc::new(pattern))?;
    let factor = CholeskyFactor::new(&symbolic, &values, Parallelism::Sequential)?;
    let mut dense = vec![0.0; n * m];
    let mut column = vec![[0.0f64; 4]; free.len()];
    let mut scratch = column.clone();
    for first in (0..m).step_by(4) {
        column.fill([0.0; 4]);
        for &(i, f, value) in rhs.iter().filter(|e| (e.1 as usize) / 4 == first / 4) {
            column[i as usize][f as usize - first] += value;
        }
        factor.solve_in_place(&mut column, &mut scratch);
        for (k, &v) in free.iter().enumerate() {
            for l in 0..4.min(m - first) {
                dense[v as usize * m + first + l] = column[k][l];
            }
        }
    }
    Ok(dense)
}

type Bilaplacian = (SymmetricPattern, Vec<f64>, Vec<(u32, u32, f64)>);

/// The free vertices' block of `L M⁻¹ L` (lower triangle) and the right-hand sides
/// `−Q_fc w_c` as `(free row, function, value)`.
fn bilaplacian(
    geometry: &Geometry,
    function_of: &[u32],
    free_index: &[u32],
    free_count: usize,
) -> Bilaplacian {
    let n = function_of.len();
    let mut pairs = Vec::new();
    for k in (0..n).filter(|&k| geometry.active(k)) {
        let row = &geometry.rows[k];
        for &(i, _) in row.iter().filter(|e| free_index[e.0 as usize] != u32::MAX) {
            for &(j, _) in row.iter().filter(|e| free_index[e.0 as usize] != u32::MAX) {
                if i < j {
                    pairs.push((free_index[i as usize], free_index[j as usize]));
                }
            }
        }
    }
    let pattern = SymmetricPattern::from_pairs(free_count, pairs);
    let mut values = vec![0.0; pattern.nnz()];
    let mut rhs = Vec::new();
    for k in (0..n).filter(|&k| geometry.active(k)) {
        let row = &geometry.rows[k];
        let inv_mass = 1.0 / geometry.mass[k];
        for &(i, a) in row {
            let fi = free_index[i as usize];
            if fi == u32::MAX {
                continue;
            }
            for &(j, b) in row {
                let fj = free_index[j as usize];
                let q = a * b * inv_mass;
                if fj != u32::MAX && fi >= fj {
                    let slot = pattern.slot(fi as usize, fj as usize).expect("in pattern");
                    values[slot] += q;
                } else if fj == u32::MAX && function_of[j as usize] != u32::MAX {
                    rhs.push((fi, function_of[j as usize], -q));
                }
            }
        }
    }
    (pattern, values, rhs)
}
