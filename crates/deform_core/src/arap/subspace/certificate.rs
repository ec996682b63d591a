//! The certificate of a subspace result: its ARAP energy measured in full space and, where the
//! caller asks, a comparison with the full solver on the same handles, held to bounds; a result
//! that misses them says so, in a flag and a typed warning.

use glam::Vec3;

use super::error::SubspaceError;
use super::system::SubspaceSolver;
use crate::arap::{ArapParams, ArapSolver, HandleTargets, SolveReport};
use crate::linalg::Parallelism;

/// What a subspace result is held to against the full solver's on the same handles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CertificateBounds {
    /// Largest distance of a vertex from the full solver's, over the bounding-box diagonal.
    pub max_distance: f64,
    /// Largest ratio of the full-space ARAP energies, subspace over full.
    pub max_energy_ratio: f64,
}

impl Default for CertificateBounds {
    /// The bounds of full-space ARAP's quality goal for a subspace.
    fn default() -> Self {
        Self {
            max_distance: 0.02,
            max_energy_ratio: 1.5,
        }
    }
}

/// The subspace result against the full solver's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Comparison {
    /// The full solver's ARAP energy.
    pub full_energy: f64,
    /// The subspace result's full-space energy over the full solver's.
    pub energy_ratio: f64,
    /// Largest distance of a vertex from the full solver's, over the bounding-box diagonal.
    pub max_distance: f64,
}

/// A bound the result misses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CertificateWarning {
    /// The shape is farther from the full solver's than the bound.
    ShapeOffBound {
        /// Largest distance over the diagonal.
        distance: f64,
        /// The bound.
        bound: f64,
    },
    /// The energy is higher than the bound allows.
    EnergyOffBound {
        /// Subspace energy over the full solver's.
        ratio: f64,
        /// The bound.
        bound: f64,
    },
}

impl std::fmt::Display for CertificateWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::ShapeOffBound { distance, bound } => write!(
                f,
                "the subspace shape is {:.2} % of the diagonal from the full solver's (bound {:.2} %)",
                100.0 * distance,
                100.0 * bound
            ),
            Self::EnergyOffBound { ratio, bound } => write!(
                f,
                "the subspace energy is {ratio:.3}x the full solver's (bound {bound}x)"
            ),
        }
    }
}

/// What a subspace result is worth: every approximation carries one.
#[derive(Debug, Clone, PartialEq)]
pub struct Certificate {
    /// The result's ARAP energy measured in full space (every vertex its own best rotation,
    /// no handle terms): comparable with the full solver's.
    pub energy: f64,
    /// Largest distance of a handle vertex from its target, over the bounding-box diagonal
    /// (hard handles are held by a stiff penalty).
    pub handle_distance: f64,
    /// Against the full solver, where asked for.
    pub comparison: Option<Comparison>,
    /// The bounds the result misses (empty when it meets them or was not compared).
    pub warnings: Vec<CertificateWarning>,
}

impl Certificate {
    /// Whether the result meets its bounds; `None` when it was not compared.
    pub fn within_bounds(&self) -> Option<bool> {
        self.comparison.map(|_| self.warnings.is_empty())
    }
}

impl SubspaceSolver {
    /// The certificate of `positions` (#V, this solver's result for `targets`, from
    /// [`positions`](Self::positions)), compared with `reference` (the full solver's result on
    /// the same handles, from [`full_reference`](Self::full_reference)) where given.
    pub fn certify(
        &self,
        targets: &HandleTargets,
        positions: &[Vec3],
        reference: Option<&[Vec3]>,
        bounds: CertificateBounds,
    ) -> Result<Certificate, SubspaceError> {
        if targets.solver_id != self.id {
            return Err(SubspaceError::ForeignBuffer("handle targets"));
        }
        let rest = self.ops.rest_positions();
        let (lo, hi) = rest
            .iter()
            .fold((rest[0], rest[0]), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
        let diagonal = (hi - lo).length().max(f64::MIN_POSITIVE);
        let energy = self.ops.energy(positions)?;
        let mut handle_distance: f64 = 0.0;
        for &(v, slot, _) in self.constrained.iter().filter(|c| c.1 != u32::MAX) {
            let t = targets.targets[slot as usize].as_dvec3();
            handle_distance = handle_distance.max(positions[v as usize].as_dvec3().distance(t));
        }
        let mut certificate = Certificate {
            energy,
            handle_distance: handle_distance / diagonal,
            comparison: None,
            warnings: Vec::new(),
        };
        if let Some(reference) = reference {
            self.compare(&mut certificate, positions, reference, diagonal, bounds)?;
        }
        Ok(certificate)
    }

    fn compare(
        &self,
        certificate: &mut Certificate,
        positions: &[Vec3],
        reference: &[Vec3],
        diagonal: f64,
        bounds: CertificateBounds,
    ) -> Result<(), SubspaceError> {
        let full_energy = self.ops.energy(reference)?;
        // energies of about nothing (handles at rest) compare as equal
        let tiny = 1e-12 * self.rest_energy + f64::MIN_POSITIVE;
        let energy_ratio = (certificate.energy + tiny) / (full_energy + tiny);
        let max_distance = positions
            .iter()
            .zip(reference)
            .map(|(p, q)| p.as_dvec3().distance(q.as_dvec3()))
            .fold(0.0, f64::max)
            / diagonal;
        certificate.comparison = Some(Comparison {
            full_energy,
            energy_ratio,
            max_distance,
        });
        if max_distance.is_nan() || max_distance > bounds.max_distance {
            certificate
                .warnings
                .push(CertificateWarning::ShapeOffBound {
                    distance: max_distance,
                    bound: bounds.max_distance,
                });
        }
        if energy_ratio.is_nan() || energy_ratio > bounds.max_energy_ratio {
            certificate
                .warnings
                .push(CertificateWarning::EnergyOffBound {
                    ratio: energy_ratio,
                    bound: bounds.max_energy_ratio,
                });
        }
        Ok(())
    }

    /// The full solver's result on this solver's handles and `targets`, from the rest shape
    /// with `params` (give it iterations enough to converge: it is the reference), for
    /// [`certify`](Self::certify). Factorizes the full system: a build-time cost.
    pub fn full_reference(
        &self,
        targets: &HandleTargets,
        params: &ArapParams,
    ) -> Result<(Vec<Vec3>, SolveReport), SubspaceError> {
        if targets.solver_id != self.id {
            return Err(SubspaceError::ForeignBuffer("handle targets"));
        }
        let full = ArapSolver::new(self.ops.clone(), &self.handles, Parallelism::Sequential)?;
        let mut full_targets = full.targets();
        for h in 0..self.handles.len() {
            full_targets.set_positions(h, targets.get(h)?)?;
        }
        let mut ws = full.workspace(params);
        let mut x: Vec<Vec3> = self
            .ops
            .rest_positions()
            .iter()
            .map(|p| p.as_vec3())
            .collect();
        let report = full.solve(&full_targets, &mut x, &mut ws, params)?;
        Ok((x, report))
    }
}
