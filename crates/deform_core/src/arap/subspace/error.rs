//! What can go wrong in building or solving an ARAP subspace.

use thiserror::Error;

use super::{MAX_CLUSTERS, MAX_FUNCTIONS};
use crate::arap::ArapError;
use crate::linalg::LinalgError;

/// What can go wrong in building or solving an ARAP subspace. Every variant names what is
/// wrong; nothing the caller passed is changed on error.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SubspaceError {
    /// The handles, targets or buffers are wrong in a way the full solver reports too.
    #[error(transparent)]
    Arap(#[from] ArapError),
    /// The number of weight functions is 0 or over [`MAX_FUNCTIONS`].
    #[error("{0} weight functions asked for; a subspace has 1 to {max}", max = MAX_FUNCTIONS)]
    FunctionCount(usize),
    /// The number of rotation clusters is 0 or over [`MAX_CLUSTERS`].
    #[error("{0} rotation clusters asked for; a subspace has 1 to {max}", max = MAX_CLUSTERS)]
    ClusterCount(usize),
    /// More rotation clusters than vertices that have a cell to fit.
    #[error("{clusters} rotation clusters asked for, but only {cells} vertices have a cell")]
    MoreClustersThanCells {
        /// Clusters asked for.
        clusters: usize,
        /// Vertices with at least one ARAP term.
        cells: usize,
    },
    /// The weights need more functions than were asked for (one per anchor region, and one
    /// more for every connected component that has no anchor).
    #[error("the subspace needs at least {needed} weight functions ({why}), {requested} asked for")]
    TooFewFunctions {
        /// The least number that works.
        needed: usize,
        /// The number asked for.
        requested: usize,
        /// What needs them.
        why: &'static str,
    },
    /// More weight functions asked for than there are vertices to place them at.
    #[error(
        "{functions} weight functions asked for, but only {vertices} distinct vertices can hold one"
    )]
    MoreFunctionsThanVertices {
        /// Functions asked for.
        functions: usize,
        /// Functions placed when the vertices ran out.
        vertices: usize,
    },
    /// A weight array has the wrong number of entries.
    #[error("{what}: expected {expected} entries, got {found}")]
    WeightLength {
        /// Which array.
        what: &'static str,
        /// Entries needed.
        expected: usize,
        /// Entries given.
        found: usize,
    },
    /// A weight is NaN or infinite.
    #[error("weight {function} of vertex {vertex} is not finite: {value}")]
    NonFiniteWeight {
        /// The vertex.
        vertex: usize,
        /// The weight function.
        function: usize,
        /// Its value.
        value: f32,
    },
    /// A weight names a function (a joint) past the subspace's count.
    #[error("vertex {vertex} has a weight for function {function}, but there are {count}")]
    FunctionOutOfRange {
        /// The vertex.
        vertex: usize,
        /// The function (joint) index.
        function: usize,
        /// Number of functions.
        count: usize,
    },
    /// An anchor region names a vertex that does not exist or holds none.
    #[error("anchor region {region} is empty or names a vertex past the mesh's {vertex_count}")]
    BadAnchor {
        /// The region.
        region: usize,
        /// Vertices of the mesh.
        vertex_count: usize,
    },
    /// Two anchor regions share a vertex.
    #[error("vertex {vertex} is in anchor region {first} and again in {second}")]
    OverlappingAnchors {
        /// The vertex.
        vertex: u32,
        /// First region.
        first: usize,
        /// Second region.
        second: usize,
    },
    /// A handle holds a vertex whose weights are all zero: no transform of the subspace moves
    /// it, so the handle cannot pull it.
    #[error(
        "handle {handle} holds vertex {vertex}, whose weights are all zero: the subspace cannot move it"
    )]
    HandleOutsideSubspace {
        /// The handle.
        handle: usize,
        /// The vertex.
        vertex: u32,
    },
    /// The hard handles' penalty weight is not a positive finite number.
    #[error("hard-handle weight {0}: it must be positive and finite")]
    InvalidHardWeight(f64),
    /// The subspace was made for a mesh with another vertex count.
    #[error("the subspace has {subspace} vertices, the operators' mesh {mesh}")]
    VertexCountMismatch {
        /// Vertices of the subspace.
        subspace: usize,
        /// Vertices of the mesh.
        mesh: usize,
    },
    /// The workspace or the targets were made for another subspace solver.
    #[error("the {0} was made for a different subspace solver")]
    ForeignBuffer(&'static str),
    /// A sparse or dense factorization failed (the weights' system or the reduced one).
    #[error("factorization failed: {0}")]
    Linalg(#[from] LinalgError),
}
