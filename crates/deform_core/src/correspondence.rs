//! Triangle correspondence between two different meshes from user markers (Sumner & Popović
//! 2004, §5), for [`DeformationTransfer::with_correspondence`](crate::transfer::DeformationTransfer::with_correspondence).
//!
//! The source reference is deformed towards the target: its vertices and one fourth vertex per
//! triangle (see [`crate::deformation_gradient`]) minimise
//! `w_S E_S + w_I E_I + w_C E_C` with the markers' source vertices held at their target vertices,
//! where `E_S = Σ_adjacent ‖T_i − T_j‖²` keeps neighbouring triangles' deformations alike,
//! `E_I = Σ ‖T_i − I‖²` keeps each deformation near the identity and `E_C = Σ_v ‖x_v − c_v‖²` pulls
//! each vertex to its closest valid point on the target (the closest point whose surface normal is
//! within 90° of the vertex's). As in the paper, `w_S = 1`, `w_I = 0.001`; the first solve has no
//! closest-point term, then `w_C` grows from 1 to 5000 in four steps, with the closest points found
//! again before each. The triangles are then matched both ways: every deformed source triangle to
//! the target triangle with the nearest centroid whose normal is within 90° of its own, and every
//! target triangle to the nearest such source triangle. Closest points and nearest centroids are
//! queried through R*-trees ([`rstar`]), never over all pairs.
//!
//! The result, [`Correspondence`], is a list of (source triangle, target triangle) pairs that
//! covers every triangle of both meshes; it can be written to and read from a small text file.

use std::io::Write;
use std::sync::Arc;

use glam::{DVec3, Vec3};
use rstar::RTree;
use rstar::primitives::GeomWithData;
use thiserror::Error;

use crate::deformation_gradient::gradient_coefficients;
use crate::linalg::{HeldSystem, LinalgError, Parallelism, SymmetricPattern, flat3, flat3_mut};
use crate::mesh::TriMesh;

/// What can go wrong while reading markers or computing or reading a correspondence.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CorrespondenceError {
    /// A marker line could not be read.
    #[error("markers, line {line}: {text} is not `source_index target_index`")]
    MarkerSyntax {
        /// 1-based line number.
        line: usize,
        /// The line, quoted as [`crate::io::quote`] does (escaped, and cut when long).
        text: String,
    },
    /// No markers were given.
    #[error("no markers: the correspondence needs at least one source/target vertex pair")]
    NoMarkers,
    /// A marker names a vertex the mesh does not have.
    #[error("marker {marker}: {mesh} vertex {vertex} is out of range ({count} vertices)")]
    MarkerOutOfRange {
        /// The marker (0-based, in file order).
        marker: usize,
        /// `"source"` or `"target"`.
        mesh: &'static str,
        /// The vertex index given.
        vertex: u32,
        /// The mesh's vertex count.
        count: usize,
    },
    /// One source vertex is given two different targets.
    #[error("markers {first} and {second} both place source vertex {vertex}")]
    DuplicateMarker {
        /// The earlier marker.
        first: usize,
        /// The later marker.
        second: usize,
        /// The source vertex.
        vertex: u32,
    },
    /// A connected part of the source has no marker, so nothing places it on the target.
    #[error("the source's connected part containing vertex {vertex} has no marker")]
    UnmarkedComponent {
        /// A vertex of that part.
        vertex: u32,
    },
    /// A reference triangle is degenerate.
    #[error("the {mesh} reference's triangle {triangle} is degenerate")]
    DegenerateTriangle {
        /// `"source"` or `"target"`.
        mesh: &'static str,
        /// The triangle.
        triangle: usize,
    },
    /// A correspondence file could not be read.
    #[error("correspondence, line {line}: {reason}")]
    FileSyntax {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A correspondence was made for other meshes.
    #[error(
        "the correspondence is for {source_file} source and {target_file} target triangles; the meshes have {source_mesh} and {target_mesh}"
    )]
    MeshMismatch {
        /// Source triangles in the file.
        source_file: usize,
        /// Target triangles in the file.
        target_file: usize,
        /// Source triangles of the mesh.
        source_mesh: usize,
        /// Target triangles of the mesh.
        target_mesh: usize,
    },
    /// A pair names a triangle past the end of its mesh.
    #[error(
        "the pair ({source_triangle}, {target_triangle}) names a triangle that does not exist: the source has {source_triangles} triangles and the target {target_triangles}"
    )]
    PairOutOfRange {
        /// The pair's source triangle.
        source_triangle: u32,
        /// The pair's target triangle.
        target_triangle: u32,
        /// Source triangles of the mesh.
        source_triangles: usize,
        /// Target triangles of the mesh.
        target_triangles: usize,
    },
    /// A target triangle has no source triangle.
    #[error("target triangle {triangle} has no corresponding source triangle")]
    UnmatchedTarget {
        /// The triangle.
        triangle: usize,
    },
    /// The sparse solve failed.
    #[error(transparent)]
    Linalg(#[from] LinalgError),
}

/// Reads marker pairs: one `source_index target_index` per line (0-based; separated by spaces, a
/// comma or a colon), `#` starting a comment, and an optional first line holding only the count
/// (as in Sumner's `.cons` files). A leading UTF-8 byte-order mark is skipped.
pub fn parse_markers(text: &str) -> Result<Vec<[u32; 2]>, CorrespondenceError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut markers = Vec::new();
    let mut first = true;
    for (k, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let fields: Vec<&str> = line
            .split(|c: char| c.is_whitespace() || c == ',' || c == ':')
            .filter(|f| !f.is_empty())
            .collect();
        let was_first = std::mem::replace(&mut first, false);
        let bad = || CorrespondenceError::MarkerSyntax {
            line: k + 1,
            text: crate::io::quote(raw),
        };
        match fields.as_slice() {
            [count] if was_first => {
                count.parse::<usize>().map_err(|_| bad())?;
            }
            [s, t] => markers.push([
                s.parse::<u32>().map_err(|_| bad())?,
                t.parse::<u32>().map_err(|_| bad())?,
            ]),
            _ => return Err(bad()),
        }
    }
    Ok(markers)
}

/// The paper's weights and schedule.
#[derive(Debug, Clone, PartialEq)]
pub struct CorrespondenceParams {
    /// `w_S`, deformation smoothness.
    pub smoothness: f64,
    /// `w_I`, deformation identity.
    pub identity: f64,
    /// `w_C` for each solve with the closest-point term (after one without).
    pub closest_point_weights: Vec<f64>,
    /// How many nearest candidates a query examines for a compatible normal before it takes the
    /// nearest regardless.
    pub candidates: usize,
}

impl Default for CorrespondenceParams {
    fn default() -> Self {
        Self {
            smoothness: 1.0,
            identity: 0.001,
            // 1 to 5000 in four (geometric) steps
            closest_point_weights: vec![1.0, 17.1, 292.4, 5000.0],
            candidates: 64,
        }
    }
}

/// Which step of [`Correspondence::compute`] has finished (for progress reports).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CorrespondenceStep {
    /// Solve `k` of `of` of the source's deformation towards the target.
    Solve {
        /// 1-based.
        k: usize,
        /// Number of solves.
        of: usize,
    },
    /// The triangles were matched.
    Matched,
}

/// Pairs of corresponding triangles (source, target) covering every triangle of both meshes.
#[derive(Debug, Clone, PartialEq)]
pub struct Correspondence {
    /// Source triangle count.
    pub source_triangles: usize,
    /// Target triangle count.
    pub target_triangles: usize,
    /// `[source triangle, target triangle]`, sorted, no duplicates.
    pub pairs: Vec<[u32; 2]>,
    /// What it was computed from, when known (see [`Provenance`]): a saved correspondence whose
    /// provenance differs from the current meshes' or markers' is stale.
    pub made_from: Option<Provenance>,
}

/// Fingerprints of what a correspondence was computed from: 64-bit FNV-1a hashes of the two
/// meshes (positions bit for bit, then triangles) and of the markers. They detect a changed
/// input, not a forged file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Provenance {
    /// The source and target meshes.
    pub meshes: u64,
    /// The marker pairs.
    pub markers: u64,
}

impl Provenance {
    /// The provenance of a correspondence of `source` and `target` through `markers`.
    pub fn of(source: &TriMesh, target: &TriMesh, markers: &[[u32; 2]]) -> Self {
        let mut meshes = Fnv::default();
        for mesh in [source, target] {
            meshes.write(&(mesh.vertex_count() as u64).to_le_bytes());
            for p in mesh.positions() {
                for c in p.to_array() {
                    meshes.write(&c.to_bits().to_le_bytes());
                }
            }
            for t in mesh.triangles() {
                for i in t {
                    meshes.write(&i.to_le_bytes());
                }
            }
        }
        let mut m = Fnv::default();
        for pair in markers {
            for i in pair {
                m.write(&i.to_le_bytes());
            }
        }
        Self {
            meshes: meshes.0,
            markers: m.0,
        }
    }
}

/// 64-bit FNV-1a.
struct Fnv(u64);

impl Default for Fnv {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    }
}

impl Correspondence {
    /// The identity correspondence of two meshes with the same triangles.
    pub fn identity(triangles: usize) -> Self {
        Self {
            source_triangles: triangles,
            target_triangles: triangles,
            pairs: (0..triangles as u32).map(|t| [t, t]).collect(),
            made_from: None,
        }
    }

    /// Computes the correspondence of `source` and `target` from `markers` (`[source vertex,
    /// target vertex]`), calling `progress` after each step. Returns it and the deformed source
    /// (#V of the source), which shows how well the source was fitted.
    pub fn compute(
        source: &TriMesh,
        target: &TriMesh,
        markers: &[[u32; 2]],
        params: &CorrespondenceParams,
        progress: &mut dyn FnMut(CorrespondenceStep),
    ) -> Result<(Self, Vec<Vec3>), CorrespondenceError> {
        check_markers(source, target, markers)?;
        let src = source.positions_f64();
        let tgt = target.positions_f64();
        let (n, f) = (src.len(), source.triangle_count());
        let tris = source.triangles();
        let g = gradient_coefficients(&src, tris).map_err(|t| {
            CorrespondenceError::DegenerateTriangle {
                mesh: "source",
                triangle: t,
            }
        })?;
        if let Some(t) =
            crate::deformation_gradient::first_degenerate_triangle(&tgt, target.triangles())
        {
            return Err(CorrespondenceError::DegenerateTriangle {
                mesh: "target",
                triangle: t,
            });
        }
        let unknowns = |t: usize| -> [u32; 4] {
            let tri = tris[t];
            [tri[0], tri[1], tri[2], (n + t) as u32]
        };
        let et = source.edge_triangles();
        let adjacent: Vec<[usize; 2]> = (0..et.edges.len())
            .flat_map(|e| {
                let ts = et.triangles_of(e);
                ts.iter()
                    .skip(1)
                    .map(move |&j| [ts[0] as usize, j as usize])
                    .collect::<Vec<_>>()
            })
            .collect();
        let mut entries = Vec::new();
        for t in 0..f {
            let u = unknowns(t);
            for a in u {
                entries.extend(u.iter().map(|&b| (a, b)));
            }
        }
        for &[i, j] in &adjacent {
            for a in unknowns(i) {
                entries.extend(unknowns(j).iter().map(|&b| (a, b)));
            }
        }
        let pattern = Arc::new(SymmetricPattern::from_pairs(n + f, entries));
        // E_S and E_I: fixed; E_C adds w_C on the vertices' diagonal
        let mut base = vec![0.0; pattern.nnz()];
        let add = |u: &[u32], c: &[DVec3], w: f64, values: &mut [f64]| {
            for (p, &r) in u.iter().enumerate() {
                for (q, &s) in u.iter().enumerate() {
                    if r >= s {
                        let slot = pattern.slot(r as usize, s as usize).expect("in pattern");
                        values[slot] += w * c[p].dot(c[q]);
                    }
                }
            }
        };
        for &[i, j] in &adjacent {
            let u: Vec<u32> = unknowns(i).iter().chain(&unknowns(j)).copied().collect();
            let c: Vec<DVec3> = g[i]
                .iter()
                .copied()
                .chain(g[j].iter().map(|x| -*x))
                .collect();
            add(&u, &c, params.smoothness, &mut base);
        }
        for (t, gt) in g.iter().enumerate() {
            add(&unknowns(t), gt, params.identity, &mut base);
        }
        // a triangle sharing no edge still needs its fourth vertex pinned down: E_I does it
        let mut held: Vec<u32> = markers.iter().map(|m| m[0]).collect();
        let mut held_values: Vec<DVec3> = markers.iter().map(|m| tgt[m[1] as usize]).collect();
        // vertices in no triangle have no equation: they stay where they are
        let mut free = vec![true; n];
        for &v in tris.iter().flatten().chain(&held) {
            free[v as usize] = false;
        }
        for v in (0..n).filter(|&v| free[v]) {
            held.push(v as u32);
            held_values.push(src[v]);
        }
        let target_normals = crate::mesh::vertex_normals(target.positions(), target.triangles());
        let target_points = point_tree(&tgt);
        let target_vertex_triangles = target.vertex_triangles();
        let mut x: Vec<DVec3> = src.clone();
        x.extend((0..f).map(|t| {
            let tri = tris[t].map(|v| src[v as usize]);
            let nrm = (tri[1] - tri[0]).cross(tri[2] - tri[0]);
            tri[0] + nrm / nrm.length().sqrt()
        }));
        let schedule: Vec<f64> = std::iter::once(0.0)
            .chain(params.closest_point_weights.iter().copied())
            .collect();
        let mut rhs = vec![DVec3::ZERO; n + f];
        let mut scratch = vec![DVec3::ZERO; n + f];
        let mut values = base.clone();
        for (step, &wc) in schedule.iter().enumerate() {
            values.copy_from_slice(&base);
            rhs.fill(DVec3::ZERO);
            for (t, gt) in g.iter().enumerate() {
                for (a, &u) in unknowns(t).iter().enumerate() {
                    rhs[u as usize] += gt[a] * params.identity;
                }
            }
            if wc > 0.0 {
                let positions: Vec<Vec3> = x[..n].iter().map(|p| p.as_vec3()).collect();
                let normals = crate::mesh::vertex_normals(&positions, tris);
                for v in 0..n {
                    let c = closest_valid_point(
                        x[v],
                        normals[v].as_dvec3(),
                        &target_points,
                        &target_normals,
                        &target_vertex_triangles,
                        target.triangles(),
                        &tgt,
                        params.candidates,
                    );
                    values[pattern.diagonal_slot(v)] += wc;
                    rhs[v] += c * wc;
                }
            }
            let system = HeldSystem::new(&pattern, &values, &held, Parallelism::Sequential)?;
            system.solve(
                flat3_mut(&mut rhs),
                flat3(&held_values),
                flat3_mut(&mut scratch),
            );
            x.copy_from_slice(&rhs);
            progress(CorrespondenceStep::Solve {
                k: step + 1,
                of: schedule.len(),
            });
        }
        let deformed: Vec<Vec3> = x[..n].iter().map(|p| p.as_vec3()).collect();
        let pairs = match_triangles(
            &deformed,
            tris,
            target.positions(),
            target.triangles(),
            params.candidates,
        );
        progress(CorrespondenceStep::Matched);
        Ok((
            Self {
                source_triangles: f,
                target_triangles: target.triangle_count(),
                pairs,
                made_from: Some(Provenance::of(source, target, markers)),
            },
            deformed,
        ))
    }

    /// Checks that the correspondence fits meshes with these triangle counts and covers every
    /// target triangle.
    pub fn check(
        &self,
        source_triangles: usize,
        target_triangles: usize,
    ) -> Result<(), CorrespondenceError> {
        if self.source_triangles != source_triangles || self.target_triangles != target_triangles {
            return Err(CorrespondenceError::MeshMismatch {
                source_file: self.source_triangles,
                target_file: self.target_triangles,
                source_mesh: source_triangles,
                target_mesh: target_triangles,
            });
        }
        let mut seen = vec![false; target_triangles];
        for p in &self.pairs {
            if p[0] as usize >= source_triangles || p[1] as usize >= target_triangles {
                return Err(CorrespondenceError::PairOutOfRange {
                    source_triangle: p[0],
                    target_triangle: p[1],
                    source_triangles,
                    target_triangles,
                });
            }
            seen[p[1] as usize] = true;
        }
        match seen.iter().position(|s| !s) {
            Some(t) => Err(CorrespondenceError::UnmatchedTarget { triangle: t }),
            None => Ok(()),
        }
    }

    /// Writes the text form: a header line `correspondence SOURCE_TRIANGLES TARGET_TRIANGLES`, then
    /// one `source target` pair per line.
    pub fn write(&self, mut out: impl Write) -> std::io::Result<()> {
        write!(
            out,
            "correspondence {} {}",
            self.source_triangles, self.target_triangles
        )?;
        match self.made_from {
            Some(p) => writeln!(out, " meshes {:016x} markers {:016x}", p.meshes, p.markers)?,
            None => writeln!(out)?,
        }
        for [s, t] in &self.pairs {
            writeln!(out, "{s} {t}")?;
        }
        Ok(())
    }

    /// Reads what [`write`](Self::write) wrote.
    pub fn read(text: &str) -> Result<Self, CorrespondenceError> {
        let mut lines = text.lines().enumerate();
        let bad = |line: usize, reason: &str| CorrespondenceError::FileSyntax {
            line: line + 1,
            reason: reason.to_owned(),
        };
        let (k, header) = lines.next().ok_or_else(|| bad(0, "empty file"))?;
        let h: Vec<&str> = header.split_whitespace().collect();
        let hex = |x: &str| u64::from_str_radix(x, 16).map_err(|_| bad(k, "bad fingerprint"));
        let (counts, made_from) = match h.as_slice() {
            ["correspondence", s, t] => ((s, t), None),
            ["correspondence", s, t, "meshes", m, "markers", k] => (
                (s, t),
                Some(Provenance {
                    meshes: hex(m)?,
                    markers: hex(k)?,
                }),
            ),
            _ => {
                return Err(bad(
                    k,
                    "expected `correspondence SOURCE TARGET [meshes HEX markers HEX]`",
                ));
            }
        };
        let source_triangles = counts
            .0
            .parse()
            .map_err(|_| bad(k, "bad source triangle count"))?;
        let target_triangles = counts
            .1
            .parse()
            .map_err(|_| bad(k, "bad target triangle count"))?;
        let mut pairs = Vec::new();
        for (k, line) in lines {
            let f: Vec<&str> = line.split_whitespace().collect();
            match f.as_slice() {
                [] => {}
                [s, t] => pairs.push([
                    s.parse().map_err(|_| bad(k, "bad source triangle"))?,
                    t.parse().map_err(|_| bad(k, "bad target triangle"))?,
                ]),
                _ => return Err(bad(k, "expected `source target`")),
            }
        }
        Ok(Self {
            source_triangles,
            target_triangles,
            pairs,
            made_from,
        })
    }
}

fn check_markers(
    source: &TriMesh,
    target: &TriMesh,
    markers: &[[u32; 2]],
) -> Result<(), CorrespondenceError> {
    if markers.is_empty() {
        return Err(CorrespondenceError::NoMarkers);
    }
    let mut first = vec![usize::MAX; source.vertex_count()];
    for (k, &[s, t]) in markers.iter().enumerate() {
        for (mesh, v, count) in [
            ("source", s, source.vertex_count()),
            ("target", t, target.vertex_count()),
        ] {
            if v as usize >= count {
                return Err(CorrespondenceError::MarkerOutOfRange {
                    marker: k,
                    mesh,
                    vertex: v,
                    count,
                });
            }
        }
        let seen = &mut first[s as usize];
        if *seen != usize::MAX {
            return Err(CorrespondenceError::DuplicateMarker {
                first: *seen,
                second: k,
                vertex: s,
            });
        }
        *seen = k;
    }
    // every connected part with triangles needs a marker
    let (labels, count) = source.connected_components();
    let mut marked = vec![false; count];
    for &[s, _] in markers {
        marked[labels[s as usize] as usize] = true;
    }
    for t in source.triangles() {
        let c = labels[t[0] as usize] as usize;
        if !marked[c] {
            return Err(CorrespondenceError::UnmarkedComponent { vertex: t[0] });
        }
    }
    Ok(())
}

/// The closest point to `p` on the target whose normal is within 90° of `normal`: among the
/// nearest target vertices (at most `candidates`), the first with a compatible normal, refined to
/// the closest point on its triangles; the nearest vertex when none is compatible.
#[allow(clippy::too_many_arguments)]
fn closest_valid_point(
    p: DVec3,
    normal: DVec3,
    points: &PointTree,
    normals: &[Vec3],
    vertex_triangles: &crate::mesh::Adjacency,
    triangles: &[[u32; 3]],
    positions: &[DVec3],
    candidates: usize,
) -> DVec3 {
    let Some(v) = nearest_compatible(points, p, candidates, |v| {
        normals[v].as_dvec3().dot(normal) > 0.0
    }) else {
        return p;
    };
    let mut best = positions[v];
    for &t in vertex_triangles.neighbours(v) {
        let tri = triangles[t as usize].map(|i| positions[i as usize]);
        let c = closest_point_on_triangle(p, tri);
        if c.distance_squared(p) < best.distance_squared(p) {
            best = c;
        }
    }
    best
}

/// Points in an R*-tree, each with its index.
type PointTree = RTree<GeomWithData<[f64; 3], u32>>;

fn point_tree(points: &[DVec3]) -> PointTree {
    RTree::bulk_load(
        points
            .iter()
            .enumerate()
            .map(|(i, p)| GeomWithData::new(p.to_array(), i as u32))
            .collect(),
    )
}

/// Among the (at most `candidates`) points nearest `p`, the first that is `compatible`; the
/// nearest when none is; `None` for an empty tree.
fn nearest_compatible(
    tree: &PointTree,
    p: DVec3,
    candidates: usize,
    compatible: impl Fn(usize) -> bool,
) -> Option<usize> {
    let mut nearest = None;
    for candidate in tree
        .nearest_neighbor_iter(&p.to_array())
        .take(candidates.max(1))
    {
        let i = candidate.data as usize;
        nearest.get_or_insert(i);
        if compatible(i) {
            return Some(i);
        }
    }
    nearest
}

/// The point of triangle `t` closest to `p` (Ericson, Real-Time Collision Detection, 5.1.5).
fn closest_point_on_triangle(p: DVec3, [a, b, c]: [DVec3; 3]) -> DVec3 {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// Both directions of the centroid matching: each triangle of one mesh to the nearest-centroid
/// triangle of the other whose normal is within 90° (the nearest when none is).
fn match_triangles(
    source: &[Vec3],
    source_triangles: &[[u32; 3]],
    target: &[Vec3],
    target_triangles: &[[u32; 3]],
    candidates: usize,
) -> Vec<[u32; 2]> {
    let centroids_and_normals = |p: &[Vec3], tris: &[[u32; 3]]| -> (Vec<DVec3>, Vec<DVec3>) {
        tris.iter()
            .map(|t| {
                let [a, b, c] = t.map(|v| p[v as usize].as_dvec3());
                ((a + b + c) / 3.0, (b - a).cross(c - a).normalize_or_zero())
            })
            .unzip()
    };
    let (sc, sn) = centroids_and_normals(source, source_triangles);
    let (tc, tn) = centroids_and_normals(target, target_triangles);
    let (source_tree, target_tree) = (point_tree(&sc), point_tree(&tc));
    let nearest = |tree: &PointTree, c: DVec3, n: DVec3, normals: &[DVec3]| {
        nearest_compatible(tree, c, candidates, |i| normals[i].dot(n) > 0.0).map(|i| i as u32)
    };
    let mut pairs: Vec<[u32; 2]> = Vec::with_capacity(sc.len() + tc.len());
    for s in 0..sc.len() {
        if let Some(t) = nearest(&target_tree, sc[s], sn[s], &tn) {
            pairs.push([s as u32, t]);
        }
    }
    for t in 0..tc.len() {
        if let Some(s) = nearest(&source_tree, tc[t], tn[t], &sn) {
            pairs.push([s, t as u32]);
        }
    }
    pairs.sort_unstable();
    pairs.dedup();
    pairs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markers_read_sumners_cons_files_and_other_separators() {
        let text = "3\n750, 3386\n524:3737 # a comment\n\n1409 3060\n";
        assert_eq!(
            parse_markers(text).unwrap(),
            vec![[750, 3386], [524, 3737], [1409, 3060]]
        );
        assert!(matches!(
            parse_markers("1 2\nx 3\n"),
            Err(CorrespondenceError::MarkerSyntax { line: 2, .. })
        ));
    }

    #[test]
    fn closest_points_on_a_triangle() {
        let t = [DVec3::ZERO, DVec3::X, DVec3::Y];
        let near = |p: DVec3, q: DVec3| closest_point_on_triangle(p, t).distance(q) < 1e-12;
        assert!(near(DVec3::new(0.2, 0.2, 1.0), DVec3::new(0.2, 0.2, 0.0)));
        assert!(near(DVec3::new(-1.0, -1.0, 0.0), DVec3::ZERO));
        assert!(near(DVec3::new(2.0, 0.0, 0.0), DVec3::X));
        assert!(near(DVec3::new(1.0, 1.0, 0.0), DVec3::new(0.5, 0.5, 0.0)));
    }
}
