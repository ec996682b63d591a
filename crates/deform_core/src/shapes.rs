//! Procedural test shapes.

use glam::Vec3;

use crate::mesh::TriMesh;

/// The closed box "bar" of the peers harness (`make_bar.py`): the surface of
/// `[0,1] × [0,1] × [0,aspect]` on a grid of square cells (`k × k × aspect·k` cells), each quad
/// split along alternating diagonals, outward oriented; the long axis is z. Vertices and
/// triangles come in the same order as `make_bar.py`'s, so results compare index by index.
pub fn box_bar(k: usize, aspect: usize) -> TriMesh {
    let (a, b, c) = (k, k, aspect * k);
    let size = 1.0 / k as f32;
    let dims = [a, b, c];
    let idx = |i: usize, j: usize, l: usize| (i * (b + 1) + j) * (c + 1) + l;
    let mut ids = vec![u32::MAX; (a + 1) * (b + 1) * (c + 1)];
    let mut positions = Vec::new();
    for i in 0..=a {
        for j in 0..=b {
            for l in 0..=c {
                if i == 0 || i == a || j == 0 || j == b || l == 0 || l == c {
                    ids[idx(i, j, l)] = positions.len() as u32;
                    positions.push(Vec3::new(i as f32, j as f32, l as f32) * size);
                }
            }
        }
    }
    let mut triangles = Vec::new();
    for ax in 0..3 {
        let others: Vec<usize> = (0..3).filter(|&d| d != ax).collect();
        let (u, v) = (others[0], others[1]);
        let cyclic = (u + 3 - ax) % 3 == 1;
        for side in [0, dims[ax]] {
            let outward = if side == dims[ax] { 1 } else { -1 };
            let flip = (if cyclic { 1 } else { -1 }) != outward;
            let at = |pu: usize, pv: usize| {
                let mut p = [0usize; 3];
                p[ax] = side;
                p[u] = pu;
                p[v] = pv;
                ids[idx(p[0], p[1], p[2])]
            };
            let mut t1 = Vec::new();
            let mut t2 = Vec::new();
            for iu in 0..dims[u] {
                for iv in 0..dims[v] {
                    let (p00, p10, p11, p01) = (
                        at(iu, iv),
                        at(iu + 1, iv),
                        at(iu + 1, iv + 1),
                        at(iu, iv + 1),
                    );
                    if (iu + iv + side) % 2 == 0 {
                        t1.push([p00, p10, p11]);
                        t2.push([p00, p11, p01]);
                    } else {
                        t1.push([p00, p10, p01]);
                        t2.push([p10, p11, p01]);
                    }
                }
            }
            for t in t1.into_iter().chain(t2) {
                triangles.push(if flip { [t[0], t[2], t[1]] } else { t });
            }
        }
    }
    TriMesh::new(positions, triangles).expect("a valid grid by construction")
}

/// The [`box_bar`] whose vertex count is closest to `n` (aspect 4), as `make_bar.py N` picks it.
pub fn box_bar_with_vertices(n: usize) -> TriMesh {
    let count = |k: usize| (k + 1) * (k + 1) * (4 * k + 1) - (k - 1) * (k - 1) * (4 * k - 1);
    let k = (1..2000).min_by_key(|&k| count(k).abs_diff(n)).unwrap_or(1);
    box_bar(k, 4)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A 1 × 1 × 6 bar with every vertex moved by up to ±0.025 (seeded): irregular triangles.
    pub(crate) fn jittered_bar() -> TriMesh {
        let mut mesh = box_bar(3, 6);
        let mut s = 7u64;
        let mut r = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 33) as f32 / (1u64 << 31) as f32) - 0.5
        };
        let p: Vec<_> = mesh
            .positions()
            .iter()
            .map(|&p| p + 0.05 * glam::Vec3::new(r(), r(), r()))
            .collect();
        mesh.set_positions(&p).expect("same count");
        mesh
    }

    #[test]
    fn bar_is_a_closed_manifold_with_outward_orientation() {
        let m = box_bar_with_vertices(5000);
        assert_eq!(m.vertex_count(), 5204);
        assert_eq!(m.triangle_count(), 10404);
        let d = m.diagnose();
        assert!(d.is_closed_manifold());
        let volume: f32 = m
            .triangles()
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| m.positions()[i as usize]);
                a.dot(b.cross(c)) / 6.0
            })
            .sum();
        assert!((volume - 4.0).abs() < 1e-3, "{volume}");
    }
}
