//! Poses nobody chose: each made by the crate's own ARAP from a seeded random drag of a mesh's
//! far end (folded, twisted a full turn, bent half a turn, squashed), its near end held.

use std::sync::Arc;

use deform_core::TriMesh;
use deform_core::arap::{ArapOperators, ArapOptions, ArapParams, ArapSolver, Handle};
use deform_core::glam::{Quat, Vec3};
use deform_core::linalg::Parallelism;

/// A small, seeded generator (xorshift64*), so that the poses are the same on every machine.
pub struct Seeded(pub u64);

impl Seeded {
    pub fn next(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 40) as f32) / (1u64 << 24) as f32
    }

    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.next()
    }

    pub fn unit_perpendicular(&mut self, axis: Vec3) -> Vec3 {
        let v = Vec3::new(
            self.range(-1.0, 1.0),
            self.range(-1.0, 1.0),
            self.range(-1.0, 1.0),
        );
        let p = v - axis * v.dot(axis);
        if p.length() > 1e-3 {
            p.normalize()
        } else {
            axis.any_orthonormal_vector()
        }
    }
}

/// The ways a seeded drag moves the mesh's far end.
#[derive(Clone, Copy, Debug)]
pub enum Drag {
    Fold,
    Twist,
    Bend,
    Squash,
}

/// A pose of `mesh` by ARAP: its near end (the lowest 12 % along its longest axis) held, its far
/// end (the highest 12 %) dragged as `drag` says, with seeded angles, axes and distances, in
/// steps of at most 30° each solved from the last (so that a full turn stays a full turn).
pub fn dragged(mesh: &TriMesh, drag: Drag, rng: &mut Seeded) -> Vec<Vec3> {
    let (lo, hi) = mesh.bounding_box();
    let extent = hi - lo;
    let axis_index = if extent.x >= extent.y && extent.x >= extent.z {
        0
    } else if extent.y >= extent.z {
        1
    } else {
        2
    };
    let axis = Vec3::AXES[axis_index];
    let length = extent[axis_index];
    let along = |p: Vec3| (p[axis_index] - lo[axis_index]) / length;
    let near: Vec<u32> = (0..mesh.vertex_count() as u32)
        .filter(|&v| along(mesh.positions()[v as usize]) < 0.12)
        .collect();
    let far: Vec<u32> = (0..mesh.vertex_count() as u32)
        .filter(|&v| along(mesh.positions()[v as usize]) > 0.88)
        .collect();
    let pivot = far
        .iter()
        .map(|&v| mesh.positions()[v as usize])
        .sum::<Vec3>()
        / far.len() as f32;
    let centre = 0.5 * (lo + hi);
    let side = rng.unit_perpendicular(axis);
    // the far end's rotation axis and angle, and where it ends up
    let (turn_axis, angle, shift) = match drag {
        Drag::Fold => {
            let angle = rng.range(150f32, 180.0).to_radians();
            (
                side.cross(axis).normalize(),
                angle,
                (centre - pivot) * rng.range(0.8, 1.2) + side * 0.3 * length,
            )
        }
        Drag::Twist => (
            axis,
            rng.range(300f32, 380.0).to_radians(),
            side * rng.range(0.0, 0.1) * length,
        ),
        Drag::Bend => {
            let angle = rng.range(170f32, 190.0).to_radians();
            (
                side.cross(axis).normalize(),
                angle,
                (centre - pivot) + side * 0.5 * length,
            )
        }
        Drag::Squash => (
            rng.unit_perpendicular(axis),
            rng.range(0f32, 25.0).to_radians(),
            -axis * rng.range(0.3, 0.5) * length,
        ),
    };
    let ops = Arc::new(ArapOperators::new(mesh, ArapOptions::default()).unwrap());
    let solver = ArapSolver::new(
        ops,
        &[Handle::hard(near), Handle::hard(far)],
        Parallelism::Sequential,
    )
    .unwrap();
    let params = ArapParams {
        max_iterations: 30,
        ..Default::default()
    };
    let mut ws = solver.workspace(&params);
    let mut targets = solver.targets();
    let mut x = mesh.positions().to_vec();
    let steps = (angle.abs() / 30f32.to_radians()).ceil().max(3.0) as usize;
    for s in 1..=steps {
        let f = s as f32 / steps as f32;
        targets
            .set_rigid(
                1,
                Quat::from_axis_angle(turn_axis, f * angle),
                pivot,
                f * shift,
            )
            .unwrap();
        solver.solve(&targets, &mut x, &mut ws, &params).unwrap();
    }
    x
}

/// A family of four seeded poses of `mesh`, one per drag.
pub fn family(mesh: &TriMesh, seed: u64) -> Vec<Vec<Vec3>> {
    let mut rng = Seeded(seed);
    [Drag::Fold, Drag::Twist, Drag::Bend, Drag::Squash]
        .into_iter()
        .map(|d| dragged(mesh, d, &mut rng))
        .collect()
}
