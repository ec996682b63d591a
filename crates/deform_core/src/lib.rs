//! # deform_core
//!
//! The Bevy-free geometry core of `bevy_deform`: checked triangle meshes, welding, mesh file
//! readers and writers, cotangent operators, sparse Cholesky with a symbolic/numeric split, and
//! an As-Rigid-As-Possible solver (Sorkine & Alexa 2007) with the spokes, spokes-and-rims and
//! smooth-rotation energies and L-BFGS or Anderson acceleration; gradient-domain (Poisson)
//! reconstruction with its editing tools (Yu et al. 2004); deformation transfer between meshes of
//! the same connectivity (Sumner & Popović 2004); and shape interpolation (Xu et al. 2005).
//!
//! Data is kept in three lifetimes, as types:
//!
//! | lifetime | type | holds |
//! |---|---|---|
//! | per topology | [`arap::ArapOperators`] | rest edges, weights, the Laplacian and its pattern |
//! | per handle set | [`arap::ArapSolver`] | which vertices are constrained, the free vertices' factorization |
//! | per frame | [`arap::ArapWorkspace`] + [`arap::ArapSolver::solve`] | rotations, right-hand sides, back-substitution into the caller's buffer |
//!
//! The gradient-domain tools follow the same split: [`poisson::PoissonOperator`] (per topology),
//! [`poisson::PoissonSystem`], [`poisson::BoundaryDeformer`], [`transfer::DeformationTransfer`]
//! and [`interpolation::PoseInterpolator`] (per constraint set or target, factorized once), and
//! their `solve`, `deform`, `transfer` and `blend` calls per frame or pose.
//!
//! Public positions are glam `Vec3` (`f32`, the same type Bevy uses); everything numerical is
//! computed in `f64`.
#![warn(missing_docs)]
// index loops read better than iterator chains in the small dense kernels here
#![allow(clippy::needless_range_loop)]

pub mod arap;
pub mod correspondence;
pub mod deformation_gradient;
pub mod geodesic;
pub mod gradient;
pub mod interpolation;
pub mod io;
pub mod linalg;
pub mod mesh;
pub mod operators;
pub mod pick;
pub mod poisson;
pub mod rotation;
pub mod shapes;
pub mod transfer;
pub mod transfer_recipe;
pub mod weld;

pub use glam;
pub use mesh::{MeshDiagnostics, MeshError, TriMesh};
pub use weld::WeldedMesh;
