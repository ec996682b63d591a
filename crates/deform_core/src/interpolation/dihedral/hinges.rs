//! Steps 1 and 2 of a blend, and what they need from the mesh: hinges (two triangles around an
//! edge) and their angles, triangles built in their own frames from three edge lengths, the
//! transition between two triangles' frames across a hinge, and the hinge graph (adjacency,
//! breadth-first order, central triangles for the anchors).

use std::f64::consts::TAU;

use glam::{DMat3, DVec3};

/// One interior edge between two triangles.
#[derive(Debug, Clone)]
pub(super) struct Hinge {
    /// The two triangles `i`, `j`.
    pub(super) triangles: [u32; 2],
    /// Per triangle: the corners holding the edge's endpoints `p`, `q` (`p < q`).
    pub(super) corners: [[u8; 2]; 2],
    /// Per triangle: +1 when `p → q` follows its winding, −1 otherwise.
    pub(super) signs: [f64; 2],
    /// The term's weight.
    pub(super) weight: f64,
}

/// A triangle's corners in its own frame from its side lengths (`l[k]`: corner k to k + 1):
/// `(0, 0, 0)`, `(l₀, 0, 0)` and the third above the first side. Lengths that break the triangle
/// inequality (possible far out in extrapolation) give a flat triangle.
pub(super) fn local_triangle(l: [f64; 3]) -> [DVec3; 3] {
    let (l01, l12, l20) = (l[0], l[1], l[2]);
    let x = (l01 * l01 + l20 * l20 - l12 * l12) / (2.0 * l01);
    let y = (l20 * l20 - x * x).max(0.0).sqrt();
    [
        DVec3::ZERO,
        DVec3::new(l01, 0.0, 0.0),
        DVec3::new(x, y, 0.0),
    ]
}

/// The angle between the half-planes of a hinge's two triangles about its edge `p → q`, from
/// the first to the second, in `[0, 2π)` (π when flat).
pub(super) fn hinge_angle(hinge: &Hinge, triangles: &[[u32; 3]], x: &[DVec3]) -> f64 {
    let tri = triangles[hinge.triangles[0] as usize];
    let [cp, cq] = hinge.corners[0];
    let d = (x[tri[cq as usize] as usize] - x[tri[cp as usize] as usize]).normalize();
    let [ui, uj] = [0, 1].map(|s| {
        let t = triangles[hinge.triangles[s] as usize].map(|v| x[v as usize]);
        let n = (t[1] - t[0]).cross(t[2] - t[0]).normalize();
        n.cross(d) * hinge.signs[s]
    });
    ui.cross(uj).dot(d).atan2(ui.dot(uj)).rem_euclid(TAU)
}

/// `R_ij = F_iᵀ F_j` for a hinge whose triangles are `local_i`, `local_j` (in their own frames)
/// and whose angle is `angle`.
pub(super) fn transition(
    hinge: &Hinge,
    local_i: &[DVec3; 3],
    local_j: &[DVec3; 3],
    angle: f64,
) -> DMat3 {
    // each triangle's frame in the hinge's frame (e₁ along p → q, e₂ into triangle i):
    // F = G Hᵀ, H its hinge frame in local coordinates, G the same in the hinge's frame
    let hinge_frame = |local: &[DVec3; 3], [cp, cq]: [u8; 2], sign: f64| {
        let d = (local[cq as usize] - local[cp as usize]).normalize();
        DMat3::from_cols(d, DVec3::new(-d.y, d.x, 0.0) * sign, DVec3::Z)
    };
    let [si, sj] = hinge.signs;
    let hi = hinge_frame(local_i, hinge.corners[0], si);
    let hj = hinge_frame(local_j, hinge.corners[1], sj);
    let (s, c) = angle.sin_cos();
    let gi = DMat3::from_cols(DVec3::X, DVec3::Y, DVec3::Z * si);
    let gj = DMat3::from_cols(DVec3::X, DVec3::new(0.0, c, s), DVec3::new(0.0, -s, c) * sj);
    let fi = gi * hi.transpose();
    let fj = gj * hj.transpose();
    fi.transpose() * fj
}

/// `a` moved by a multiple of 2π into `(−π, π]`.
pub(crate) fn wrap_pi(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w > std::f64::consts::PI { w - TAU } else { w }
}

/// Per triangle, the triangles it shares a hinge with.
pub(super) fn hinge_adjacency(f_count: usize, hinges: &[Hinge]) -> Vec<Vec<u32>> {
    let mut adjacency = vec![Vec::new(); f_count];
    for h in hinges {
        let [i, j] = h.triangles;
        adjacency[i as usize].push(j);
        adjacency[j as usize].push(i);
    }
    adjacency
}

/// Breadth-first search from each root in turn over triangles not reached yet: the order in
/// which triangles are reached (each root first in its component) and each one's parent
/// (`u32::MAX` for roots).
pub(super) fn breadth_first(adjacency: &[Vec<u32>], roots: &[u32]) -> (Vec<u32>, Vec<u32>) {
    let mut parent = vec![u32::MAX; adjacency.len()];
    let mut seen = vec![false; adjacency.len()];
    let mut order = Vec::with_capacity(adjacency.len());
    for &root in roots {
        if seen[root as usize] {
            continue;
        }
        seen[root as usize] = true;
        let start = order.len();
        order.push(root);
        let mut head = start;
        while head < order.len() {
            let t = order[head] as usize;
            head += 1;
            for &u in &adjacency[t] {
                if !seen[u as usize] {
                    seen[u as usize] = true;
                    parent[u as usize] = t as u32;
                    order.push(u);
                }
            }
        }
    }
    (order, parent)
}

/// One triangle per component of the hinge graph, near its centre (the middle of a longest
/// breadth-first path, found by two searches), so that frames drift least far from it.
pub(super) fn central_triangles(adjacency: &[Vec<u32>]) -> Vec<u32> {
    let all: Vec<u32> = (0..adjacency.len() as u32).collect();
    let (order, parent) = breadth_first(adjacency, &all);
    let mut anchors = Vec::new();
    let mut start = 0;
    while start < order.len() {
        // the component of order[start] runs to the next root
        let end = (start + 1..order.len())
            .find(|&i| parent[order[i] as usize] == u32::MAX)
            .unwrap_or(order.len());
        let far = order[end - 1];
        let (path_order, path_parent) = breadth_first(adjacency, &[far]);
        let mut t = *path_order.last().expect("the root is reached");
        let mut path = vec![t];
        while path_parent[t as usize] != u32::MAX {
            t = path_parent[t as usize];
            path.push(t);
        }
        anchors.push(path[path.len() / 2]);
        start = end;
    }
    anchors
}
