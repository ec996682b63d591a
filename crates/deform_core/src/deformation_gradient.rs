//! Per-triangle deformation gradients (Sumner & Popović 2004): the affine map taking a reference
//! triangle onto a deformed one, made unique by a fourth vertex along each triangle's normal,
//! `v₄ = v₁ + (v₂ − v₁) × (v₃ − v₁) / √‖(v₂ − v₁) × (v₃ − v₁)‖`, so that the normal direction
//! scales like the triangle's size. With `V = [v₂ − v₁, v₃ − v₁, v₄ − v₁]` at the reference and
//! `Ṽ` the same on the deformed triangle, the gradient is `Q = Ṽ V⁻¹`.

use glam::{DMat3, DVec3};

/// The frame `[v₂ − v₁, v₃ − v₁, v₄ − v₁]` of a triangle, or `None` when it is degenerate (zero
/// area, or twice its area at most `1e-12` of its longest edge squared).
pub fn triangle_frame(v: [DVec3; 3]) -> Option<DMat3> {
    let (e1, e2) = (v[1] - v[0], v[2] - v[0]);
    let n = e1.cross(e2);
    let double_area = n.length();
    let longest = e1
        .length_squared()
        .max(e2.length_squared())
        .max((v[2] - v[1]).length_squared());
    // written so that NaN counts as degenerate
    if !double_area.is_finite()
        || double_area.partial_cmp(&(1e-12 * longest)) != Some(std::cmp::Ordering::Greater)
    {
        return None;
    }
    Some(DMat3::from_cols(e1, e2, n / double_area.sqrt()))
}

/// Per triangle, the coefficients `G = D V⁻¹` (as its 4 rows, `D = [[−1,−1,−1],[1,0,0],[0,1,0],
/// [0,0,1]]`, `V` the [`triangle_frame`]) of its gradient on its four unknowns (three corners and
/// the fourth vertex): `T(x) = Σ_a x_a G[a]ᵀ`. `Err(t)`: triangle `t` is degenerate.
pub fn gradient_coefficients(
    positions: &[DVec3],
    triangles: &[[u32; 3]],
) -> Result<Vec<[DVec3; 4]>, usize> {
    triangles
        .iter()
        .enumerate()
        .map(|(t, tri)| {
            let inv = triangle_frame(tri.map(|i| positions[i as usize]))
                .ok_or(t)?
                .inverse();
            let (r1, r2, r3) = (inv.row(0), inv.row(1), inv.row(2));
            Ok([-(r1 + r2 + r3), r1, r2, r3])
        })
        .collect()
}

/// The first triangle of `triangles` that is degenerate at `positions` (see [`triangle_frame`]).
/// Indices must be in range.
pub fn first_degenerate_triangle(positions: &[DVec3], triangles: &[[u32; 3]]) -> Option<usize> {
    triangles
        .iter()
        .position(|t| triangle_frame(t.map(|i| positions[i as usize])).is_none())
}

/// The deformation gradients taking each triangle of `reference` onto the same triangle of
/// `deformed` (#F, out). Returns the first degenerate triangle of the reference (`Err(t)`);
/// degenerate deformed triangles give singular gradients, which is what they are.
pub fn deformation_gradients(
    reference: &[DVec3],
    deformed: &[DVec3],
    triangles: &[[u32; 3]],
    out: &mut Vec<DMat3>,
) -> Result<(), usize> {
    out.clear();
    out.reserve(triangles.len());
    for (f, t) in triangles.iter().enumerate() {
        let at = |x: &[DVec3]| t.map(|i| x[i as usize]);
        let v = triangle_frame(at(reference)).ok_or(f)?;
        let d = at(deformed);
        let (e1, e2) = (d[1] - d[0], d[2] - d[0]);
        let n = e1.cross(e2);
        let len = n.length().sqrt();
        let n = if len > 0.0 { n / len } else { DVec3::ZERO };
        out.push(DMat3::from_cols(e1, e2, n) * v.inverse());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rigid_motion_has_its_rotation_as_gradient() {
        let p = vec![DVec3::ZERO, DVec3::X, DVec3::new(0.3, 0.8, 0.1)];
        let r = glam::DQuat::from_axis_angle(DVec3::new(1.0, 1.0, 0.2).normalize(), 2.0);
        let q: Vec<DVec3> = p
            .iter()
            .map(|x| r * *x + DVec3::new(4.0, 5.0, 6.0))
            .collect();
        let mut g = Vec::new();
        deformation_gradients(&p, &q, &[[0, 1, 2]], &mut g).unwrap();
        let expected = DMat3::from_quat(r);
        assert!(
            (g[0] - expected)
                .to_cols_array()
                .iter()
                .all(|d| d.abs() < 1e-12)
        );
        // a uniform scale by 2 scales the normal by 2 as well (the √ area construction)
        let s: Vec<DVec3> = p.iter().map(|x| *x * 2.0).collect();
        deformation_gradients(&p, &s, &[[0, 1, 2]], &mut g).unwrap();
        assert!(
            (g[0] - DMat3::IDENTITY * 2.0)
                .to_cols_array()
                .iter()
                .all(|d| d.abs() < 1e-12)
        );
        let flat = vec![DVec3::ZERO, DVec3::X, DVec3::X * 2.0];
        assert_eq!(
            deformation_gradients(&flat, &flat, &[[0, 1, 2]], &mut g),
            Err(0)
        );
    }
}
