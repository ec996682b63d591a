//! Distances over a mesh's edge graph (Dijkstra), the "geodesic" distance of Yu et al.'s handle
//! weights: exact along edges, an overestimate of the true geodesic by a few percent on
//! irregular meshes, smooth enough to blend transforms.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use crate::mesh::Adjacency;

/// Shortest edge-path distance from the nearest of `sources` to every vertex (#V), over the
/// one-rings `rings` with vertex positions `positions`. Unreachable vertices get `f64::INFINITY`;
/// out-of-range sources are ignored.
pub fn edge_distances(positions: &[glam::Vec3], rings: &Adjacency, sources: &[u32]) -> Vec<f64> {
    let n = positions.len();
    let mut dist = vec![f64::INFINITY; n];
    let mut heap = BinaryHeap::new();
    for &s in sources {
        if (s as usize) < n && dist[s as usize] != 0.0 {
            dist[s as usize] = 0.0;
            heap.push(Entry(0.0, s));
        }
    }
    while let Some(Entry(d, v)) = heap.pop() {
        if d > dist[v as usize] {
            continue;
        }
        let p = positions[v as usize].as_dvec3();
        for &w in rings.neighbours(v as usize) {
            let nd = d + p.distance(positions[w as usize].as_dvec3());
            if nd < dist[w as usize] {
                dist[w as usize] = nd;
                heap.push(Entry(nd, w));
            }
        }
    }
    dist
}

/// A min-heap entry: distance, vertex.
#[derive(PartialEq)]
struct Entry(f64, u32);

impl Eq for Entry {}

impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        other.0.total_cmp(&self.0).then(other.1.cmp(&self.1))
    }
}

impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances_along_the_bar_grow_with_height() {
        let mesh = crate::shapes::box_bar(2, 4);
        let p = mesh.positions();
        let bottom: Vec<u32> = (0..p.len() as u32)
            .filter(|&v| p[v as usize].z < 1e-4)
            .collect();
        let d = edge_distances(p, &mesh.one_rings(), &bottom);
        for (v, q) in p.iter().enumerate() {
            // shortest paths run along the grid: at least the height, at most height + 1
            assert!(
                d[v] >= q.z as f64 - 1e-6 && d[v] <= q.z as f64 + 1.0 + 1e-6,
                "{v}"
            );
        }
        let none = edge_distances(p, &mesh.one_rings(), &[]);
        assert!(none.iter().all(|d| d.is_infinite()));
    }
}
