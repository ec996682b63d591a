//! Rotation clusters for the local step: vertices whose weight vectors are alike share one
//! rotation (Jacobson et al. 2012, "Fast Automatic Skinning Transformations"), found by k-means
//! in weight space from a seed, so that a frame fits `C` rotations however many vertices the
//! mesh has.

use super::error::SubspaceError;
use super::weights::Subspace;
use super::{MAX_CLUSTERS, SplitMix64};

/// Most k-means (Lloyd) rounds; they stop sooner when under one vertex in two hundred changes
/// cluster.
const MOST_ROUNDS: usize = 20;

/// Which rotation cluster each vertex's cell belongs to. Build once per subspace (it depends on
/// the weights only) with [`k_means`](Self::k_means), or give your own labels
/// ([`from_labels`](Self::from_labels)).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RotationClusters {
    cluster_of: Vec<u32>,
    count: usize,
}

impl RotationClusters {
    /// `count` clusters of the vertices of `subspace` by k-means on their weight vectors
    /// (k-means++ seeding from `seed`, then up to 20 Lloyd rounds, until under one vertex in two
    /// hundred changes cluster): the same seed gives the
    /// same clusters. Every cluster holds at least one vertex; vertices with equal weights are
    /// split between clusters when there are fewer distinct weight vectors than clusters.
    pub fn k_means(subspace: &Subspace, count: usize, seed: u64) -> Result<Self, SubspaceError> {
        let n = subspace.vertex_count();
        check_cluster_count(count, n)?;
        let m = subspace.function_count();
        let mut rng = SplitMix64(seed);
        let mut centers = seed_centers(subspace, count, &mut rng);
        let mut cluster_of = vec![u32::MAX; n];
        let mut distance = vec![0.0; n];
        for _ in 0..MOST_ROUNDS {
            let changed = assign(subspace, &centers, &mut cluster_of, &mut distance);
            let sizes = recenter(subspace, &cluster_of, &mut centers, m);
            let refilled = refill_empty(subspace, &sizes, &mut cluster_of, &distance, &mut centers);
            // a round that moves under one vertex in two hundred changes the clusters no more
            // than the seeding's chance does
            if !refilled && changed * 200 <= n {
                break;
            }
        }
        Ok(Self { cluster_of, count })
    }

    /// Clusters from `labels` (one per vertex, each below `count`; every cluster used).
    pub fn from_labels(labels: Vec<u32>, count: usize) -> Result<Self, SubspaceError> {
        check_cluster_count(count, labels.len())?;
        let mut used = vec![false; count];
        for (vertex, &l) in labels.iter().enumerate() {
            if l as usize >= count {
                return Err(SubspaceError::FunctionOutOfRange {
                    vertex,
                    function: l as usize,
                    count,
                });
            }
            used[l as usize] = true;
        }
        if let Some(empty) = used.iter().position(|u| !u) {
            return Err(SubspaceError::MoreClustersThanCells {
                clusters: count,
                cells: empty,
            });
        }
        Ok(Self {
            cluster_of: labels,
            count,
        })
    }

    /// Number of clusters `C`.
    pub fn count(&self) -> usize {
        self.count
    }

    /// The cluster of each vertex, #V.
    pub fn labels(&self) -> &[u32] {
        &self.cluster_of
    }
}

fn check_cluster_count(count: usize, vertices: usize) -> Result<(), SubspaceError> {
    if count == 0 || count > MAX_CLUSTERS {
        return Err(SubspaceError::ClusterCount(count));
    }
    if count > vertices {
        return Err(SubspaceError::MoreClustersThanCells {
            clusters: count,
            cells: vertices,
        });
    }
    Ok(())
}

/// `‖w_v − c‖²` for vertex `v`'s sparse weights and a dense center with `‖c‖² = c2`.
fn distance2(subspace: &Subspace, v: usize, center: &[f64], c2: f64) -> f64 {
    let mut d = c2;
    for &(f, w) in subspace.weights(v) {
        d += w * w - 2.0 * w * center[f as usize];
    }
    d.max(0.0)
}

/// k-means++ seeding: the first center a random vertex, each next one drawn with probability
/// proportional to its squared distance from the centers so far (a vertex not yet a center
/// when every distance is zero).
fn seed_centers(subspace: &Subspace, count: usize, rng: &mut SplitMix64) -> Vec<Vec<f64>> {
    let n = subspace.vertex_count();
    let m = subspace.function_count();
    let dense = |v: usize| {
        let mut c = vec![0.0; m];
        for &(f, w) in subspace.weights(v) {
            c[f as usize] = w;
        }
        c
    };
    let mut chosen = vec![false; n];
    let first = rng.below(n);
    chosen[first] = true;
    let mut centers = vec![dense(first)];
    let mut nearest: Vec<f64> = (0..n)
        .map(|v| distance2(subspace, v, &centers[0], norm2(&centers[0])))
        .collect();
    while centers.len() < count {
        let total: f64 = nearest.iter().sum();
        let pick = if total > 0.0 {
            let mut r = rng.unit() * total;
            (0..n)
                .find(|&v| {
                    r -= nearest[v];
                    r <= 0.0 && nearest[v] > 0.0
                })
                .unwrap_or_else(|| nearest.iter().rposition(|&d| d > 0.0).unwrap_or(0))
        } else {
            let start = rng.below(n);
            (0..n)
                .map(|k| (start + k) % n)
                .find(|&v| !chosen[v])
                .unwrap_or(start)
        };
        chosen[pick] = true;
        let c = dense(pick);
        let c2 = norm2(&c);
        for (v, d) in nearest.iter_mut().enumerate() {
            *d = d.min(distance2(subspace, v, &c, c2));
        }
        centers.push(c);
    }
    centers
}

fn norm2(c: &[f64]) -> f64 {
    c.iter().map(|x| x * x).sum()
}

/// Each vertex to its nearest center (ties to the lower index, and to its own cluster); its
/// squared distance into `distance`. Returns how many vertices changed cluster. The centers are
/// read function by function (`‖w‖² + ‖c_k‖² − 2 Σ_f w_f c_k[f]` for every `k` at once), so
/// that a vertex costs its non-zero weights times `C`, in vector lanes.
fn assign(
    subspace: &Subspace,
    centers: &[Vec<f64>],
    cluster_of: &mut [u32],
    distance: &mut [f64],
) -> usize {
    let count = centers.len();
    let m = subspace.function_count();
    let norms: Vec<f64> = centers.iter().map(|c| norm2(c)).collect();
    let mut by_function = vec![0.0; m * count];
    for (k, c) in centers.iter().enumerate() {
        for (f, x) in c.iter().enumerate() {
            by_function[f * count + k] = *x;
        }
    }
    let mut d = vec![0.0; count];
    let mut changed = 0;
    for v in 0..cluster_of.len() {
        let row = subspace.weights(v);
        let w2: f64 = row.iter().map(|e| e.1 * e.1).sum();
        for (dk, nk) in d.iter_mut().zip(&norms) {
            *dk = w2 + nk;
        }
        for &(f, w) in row {
            let column = &by_function[f as usize * count..(f as usize + 1) * count];
            for (dk, ck) in d.iter_mut().zip(column) {
                *dk -= 2.0 * w * ck;
            }
        }
        let own = cluster_of[v];
        let mut best = (f64::INFINITY, own);
        for (k, &dk) in d.iter().enumerate() {
            if dk < best.0 || (dk == best.0 && k as u32 == own) {
                best = (dk, k as u32);
            }
        }
        changed += usize::from(best.1 != own);
        cluster_of[v] = best.1;
        distance[v] = best.0.max(0.0);
    }
    changed
}

/// Each center the mean of its vertices' weights; returns the clusters' sizes.
fn recenter(
    subspace: &Subspace,
    cluster_of: &[u32],
    centers: &mut [Vec<f64>],
    m: usize,
) -> Vec<usize> {
    let mut sizes = vec![0usize; centers.len()];
    for c in centers.iter_mut() {
        c.fill(0.0);
    }
    for (v, &k) in cluster_of.iter().enumerate() {
        sizes[k as usize] += 1;
        for &(f, w) in subspace.weights(v) {
            centers[k as usize][f as usize] += w;
        }
    }
    for (c, &s) in centers.iter_mut().zip(&sizes) {
        if s > 0 {
            let inv = 1.0 / s as f64;
            c.iter_mut().take(m).for_each(|x| *x *= inv);
        }
    }
    sizes
}

/// Gives every empty cluster the vertex farthest from its center among those of clusters with
/// more than one vertex; returns whether any was empty.
fn refill_empty(
    subspace: &Subspace,
    sizes: &[usize],
    cluster_of: &mut [u32],
    distance: &[f64],
    centers: &mut [Vec<f64>],
) -> bool {
    let mut sizes = sizes.to_vec();
    let mut refilled = false;
    for k in 0..sizes.len() {
        if sizes[k] > 0 {
            continue;
        }
        let far = (0..cluster_of.len())
            .filter(|&v| sizes[cluster_of[v] as usize] > 1)
            .max_by(|&a, &b| distance[a].total_cmp(&distance[b]).then(b.cmp(&a)));
        let Some(far) = far else { break };
        sizes[cluster_of[far] as usize] -= 1;
        sizes[k] = 1;
        cluster_of[far] = k as u32;
        centers[k].fill(0.0);
        for &(f, w) in subspace.weights(far) {
            centers[k][f as usize] = w;
        }
        refilled = true;
    }
    refilled
}
