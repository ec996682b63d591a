//! [`DeformDiagnostics`]: what the deformation plugin holds and does, as Bevy diagnostics.

use bevy::diagnostic::{Diagnostic, DiagnosticPath, Diagnostics, RegisterDiagnostic};
use bevy::prelude::*;

use super::{DeformCache, DeformableStats};

/// The paths of the plugin's diagnostics in Bevy's `DiagnosticsStore`, measured every frame at
/// the end of [`DeformSystems::Writeback`](super::DeformSystems::Writeback) (read them with
/// `DiagnosticsStore::get(&path)` and `Diagnostic::value`, or show them with Bevy's
/// `LogDiagnosticsPlugin`).
///
/// ```no_run
/// # use bevy::prelude::*;
/// # use bevy::diagnostic::DiagnosticsStore;
/// # use bevy_deform::prelude::*;
/// fn show(store: Res<DiagnosticsStore>) {
///     let solvers = store.get(&DeformDiagnostics::SHARED_SOLVERS).and_then(|d| d.value());
///     info!("{solvers:?} factorized solvers in use");
/// }
/// ```
#[derive(Debug, Clone, Copy)]
pub struct DeformDiagnostics;

impl DeformDiagnostics {
    /// Factorized solvers in use, shared by the deformables with the same mesh, settings and
    /// handle layout.
    pub const SHARED_SOLVERS: DiagnosticPath =
        DiagnosticPath::const_new("bevy_deform/shared_solvers");
    /// Entries of the shared cache: operators, solvers and precomputations in flight. Bounded by
    /// what live deformables use; 0 with none.
    pub const CACHE_ENTRIES: DiagnosticPath =
        DiagnosticPath::const_new("bevy_deform/cache_entries");
    /// Milliseconds the frame's solves took, all deformables together.
    pub const SOLVE_MS: DiagnosticPath = DiagnosticPath::const_new("bevy_deform/solve_ms");
}

pub(super) fn register(app: &mut App) {
    app.register_diagnostic(Diagnostic::new(DeformDiagnostics::SHARED_SOLVERS))
        .register_diagnostic(Diagnostic::new(DeformDiagnostics::CACHE_ENTRIES))
        .register_diagnostic(Diagnostic::new(DeformDiagnostics::SOLVE_MS).with_suffix(" ms"));
}

pub(super) fn measure(
    cache: Res<DeformCache>,
    stats: Query<&DeformableStats>,
    mut diagnostics: Diagnostics,
) {
    diagnostics.add_measurement(&DeformDiagnostics::SHARED_SOLVERS, || {
        cache.solver_count() as f64
    });
    diagnostics.add_measurement(&DeformDiagnostics::CACHE_ENTRIES, || cache.len() as f64);
    diagnostics.add_measurement(&DeformDiagnostics::SOLVE_MS, || {
        stats.iter().map(|s| s.solve_ms as f64).sum()
    });
}
