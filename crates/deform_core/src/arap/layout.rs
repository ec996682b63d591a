//! The handle set as the solve reads it: each vertex's [`Role`] ([`assign_roles`], validated
//! against the mesh), and the [`HandleLayout`] built from the roles (held and soft vertices with
//! their target slots, the regions of held vertices).

use super::operators::ArapOperators;
use super::{ArapError, Constraint, Handle};

/// How the solver treats a vertex.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Role {
    Free,
    /// Exactly at `targets[slot]`.
    Hard {
        slot: u32,
    },
    /// Pulled towards `targets[slot]` with diagonal weight `d` (energy `κ d ‖x − t‖²`).
    Soft {
        slot: u32,
        d: f64,
    },
    /// In a component without handles: held at its rest position.
    Pinned,
}

/// A handle set as the solve reads it: which vertices are held or soft, with their target slots,
/// and the regions of held vertices.
#[derive(Debug)]
pub(super) struct HandleLayout {
    pub(super) handles: Vec<Handle>,
    pub(super) offsets: Vec<usize>,
    /// Vertices held at their targets or rest positions, with their target slot (`u32::MAX` for pinned).
    pub(super) held: Vec<(u32, u32)>,
    pub(super) soft: Vec<(u32, u32, f64)>,
    pub(super) pinned_count: usize,
    /// Per vertex, the region of held vertices (connected through mesh edges) it belongs to,
    /// `u32::MAX` for vertices that are not held.
    pub(super) vertex_region: Vec<u32>,
    pub(super) region_count: usize,
}

/// Each vertex's role under `handles` (validated against the operators' mesh), and where each
/// handle's targets start.
pub(super) fn assign_roles(
    ops: &ArapOperators,
    handles: &[Handle],
) -> Result<(Vec<Role>, Vec<usize>), ArapError> {
    let n = ops.vertex_count();
    let mut roles = vec![Role::Free; n];
    let mut owner = vec![u32::MAX; n];
    let mut offsets = Vec::with_capacity(handles.len() + 1);
    offsets.push(0);
    let mut slot = 0u32;
    for (h, handle) in handles.iter().enumerate() {
        if handle.vertices.is_empty() {
            return Err(ArapError::EmptyHandle { handle: h });
        }
        if let Constraint::Soft { weight } = handle.constraint
            && (!weight.is_finite() || weight <= 0.0)
        {
            return Err(ArapError::InvalidSoftWeight { handle: h, weight });
        }
        for &v in &handle.vertices {
            if v as usize >= n {
                return Err(ArapError::HandleVertexOutOfRange {
                    handle: h,
                    vertex: v,
                    vertex_count: n,
                });
            }
            if owner[v as usize] != u32::MAX {
                return Err(ArapError::OverlappingHandles {
                    vertex: v,
                    first: owner[v as usize] as usize,
                    second: h,
                });
            }
            owner[v as usize] = h as u32;
            roles[v as usize] = match handle.constraint {
                Constraint::Hard => Role::Hard { slot },
                Constraint::Soft { weight } => {
                    let diag = ops.laplacian[ops.pattern.diagonal_slot(v as usize)];
                    let stiffness = diag
                        .abs()
                        .max(1e-3 * ops.mean_diagonal)
                        .max(f64::MIN_POSITIVE);
                    Role::Soft {
                        slot,
                        d: weight * stiffness,
                    }
                }
            };
            slot += 1;
        }
        offsets.push(slot as usize);
    }
    // components without any handle are pinned at rest
    let mut has_handle = vec![false; ops.component_count];
    for (v, r) in roles.iter().enumerate() {
        if *r != Role::Free {
            has_handle[ops.component[v] as usize] = true;
        }
    }
    for (v, role) in roles.iter_mut().enumerate() {
        if !has_handle[ops.component[v] as usize] {
            *role = Role::Pinned;
        }
    }
    Ok((roles, offsets))
}

/// `handles` as a set of vertices each with its constraint (`u64::MAX` for hard, the soft
/// weight's bits otherwise), sorted by vertex.
pub(super) fn handle_set(handles: &[Handle]) -> Vec<(u32, u64)> {
    let mut set: Vec<(u32, u64)> = handles
        .iter()
        .flat_map(|h| {
            let constraint = match h.constraint {
                Constraint::Hard => u64::MAX,
                Constraint::Soft { weight } => weight.to_bits(),
            };
            h.vertices.iter().map(move |&v| (v, constraint))
        })
        .collect();
    set.sort_unstable();
    set
}

impl HandleLayout {
    /// The layout of `handles`, whose vertices have `roles` (targets starting at `offsets`).
    pub(super) fn new(
        ops: &ArapOperators,
        handles: &[Handle],
        offsets: Vec<usize>,
        roles: &[Role],
    ) -> Self {
        let n = roles.len();
        let mut held = Vec::new();
        let mut soft = Vec::new();
        let mut pinned_count = 0;
        for (v, role) in roles.iter().enumerate() {
            match *role {
                Role::Free => {}
                Role::Soft { slot, d } => soft.push((v as u32, slot, d)),
                Role::Hard { slot } => held.push((v as u32, slot)),
                Role::Pinned => {
                    held.push((v as u32, u32::MAX));
                    pinned_count += 1;
                }
            }
        }
        // regions of held vertices, for InitialGuess::PropagatedRotations
        let mut uf = crate::mesh::UnionFind::new(n);
        for &(v, _) in &held {
            for &(_, other) in ops.vertex_slots.of(v as usize) {
                if roles[other as usize].is_held() {
                    uf.union(v as usize, other as usize);
                }
            }
        }
        let mut region_of_root = vec![u32::MAX; n];
        let mut region_count = 0usize;
        let mut vertex_region = vec![u32::MAX; n];
        for &(v, _) in &held {
            let root = uf.find(v as usize);
            if region_of_root[root] == u32::MAX {
                region_of_root[root] = region_count as u32;
                region_count += 1;
            }
            vertex_region[v as usize] = region_of_root[root];
        }
        Self {
            handles: handles.to_vec(),
            offsets,
            held,
            soft,
            pinned_count,
            vertex_region,
            region_count,
        }
    }
}

impl Role {
    /// Whether the vertex is held (at a target or at rest), out of the factor.
    pub(super) fn is_held(self) -> bool {
        matches!(self, Role::Hard { .. } | Role::Pinned)
    }
}
