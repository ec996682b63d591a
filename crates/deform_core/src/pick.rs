//! Ray picking on a deformed surface: [`pick_posed`] tests a ray against the positions a mesh
//! shows (deformed, blended or skinned) and gives the hit both there and on the same mesh's rest
//! positions, where a handle on the point belongs.

use glam::Vec3;

/// Where a ray meets a posed surface, from [`pick_posed`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PosedHit {
    /// The triangle hit (an index into the triangle list).
    pub triangle: usize,
    /// Distance along the ray, in units of its direction's length.
    pub distance: f32,
    /// The point hit, on the posed positions.
    pub posed: Vec3,
    /// The same point of the surface on the rest positions (the same barycentric point of the
    /// rest triangle).
    pub rest: Vec3,
}

/// The first triangle that the ray from `origin` along `direction` meets (either face), tested
/// on the `posed` positions; `rest` are the same vertices at rest. Triangles naming a vertex
/// that `posed` or `rest` lacks, and degenerate ones, are skipped. `None` when the ray misses.
pub fn pick_posed(
    origin: Vec3,
    direction: Vec3,
    triangles: &[[u32; 3]],
    posed: &[Vec3],
    rest: &[Vec3],
) -> Option<PosedHit> {
    let mut best: Option<PosedHit> = None;
    for (t, tri) in triangles.iter().enumerate() {
        let [Some(a), Some(b), Some(c)] = tri.map(|i| posed.get(i as usize)) else {
            continue;
        };
        // Möller–Trumbore, both faces
        let (e1, e2) = (*b - *a, *c - *a);
        let p = direction.cross(e2);
        let det = e1.dot(p);
        if det.abs() < f32::EPSILON * e1.length() * e2.length() * direction.length() {
            continue;
        }
        let s = origin - *a;
        let u = s.dot(p) / det;
        let q = s.cross(e1);
        let v = direction.dot(q) / det;
        if u < 0.0 || v < 0.0 || u + v > 1.0 {
            continue;
        }
        let distance = e2.dot(q) / det;
        if distance < 0.0 || best.is_some_and(|h| h.distance <= distance) {
            continue;
        }
        let [Some(ra), Some(rb), Some(rc)] = tri.map(|i| rest.get(i as usize)) else {
            continue;
        };
        best = Some(PosedHit {
            triangle: t,
            distance,
            posed: origin + direction * distance,
            rest: *ra * (1.0 - u - v) + *rb * u + *rc * v,
        });
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two unit squares facing +z, at z = 0 and z = -1, each two triangles; the posed copy
    /// moved by (10, 0, 0) and stretched twice along x.
    fn squares() -> (Vec<[u32; 3]>, Vec<Vec3>, Vec<Vec3>) {
        let mut rest = Vec::new();
        let mut triangles = Vec::new();
        for z in [0.0, -1.0] {
            let base = rest.len() as u32;
            rest.extend([
                Vec3::new(0.0, 0.0, z),
                Vec3::new(1.0, 0.0, z),
                Vec3::new(1.0, 1.0, z),
                Vec3::new(0.0, 1.0, z),
            ]);
            triangles.extend([[base, base + 1, base + 2], [base, base + 2, base + 3]]);
        }
        let posed = rest
            .iter()
            .map(|p| Vec3::new(10.0 + 2.0 * p.x, p.y, p.z))
            .collect();
        (triangles, posed, rest)
    }

    #[test]
    fn the_nearest_hit_on_the_posed_surface_maps_to_the_same_point_at_rest() {
        let (triangles, posed, rest) = squares();
        let hit = pick_posed(
            Vec3::new(11.5, 0.25, 5.0),
            Vec3::NEG_Z,
            &triangles,
            &posed,
            &rest,
        )
        .expect("a hit");
        // the front square (z = 0), not the one behind it
        assert!(hit.triangle < 2);
        assert!((hit.distance - 5.0).abs() < 1e-5);
        assert!(hit.posed.distance(Vec3::new(11.5, 0.25, 0.0)) < 1e-5);
        assert!(hit.rest.distance(Vec3::new(0.75, 0.25, 0.0)) < 1e-5);
        // from behind, the back square first (either face counts)
        let back = pick_posed(
            Vec3::new(11.5, 0.25, -5.0),
            Vec3::Z,
            &triangles,
            &posed,
            &rest,
        )
        .expect("a hit");
        assert!(back.triangle >= 2);
    }

    #[test]
    fn the_rest_positions_are_not_what_the_ray_is_tested_against() {
        let (triangles, posed, rest) = squares();
        // through the rest squares, but past the posed ones
        let miss = pick_posed(
            Vec3::new(0.5, 0.5, 5.0),
            Vec3::NEG_Z,
            &triangles,
            &posed,
            &rest,
        );
        assert_eq!(miss, None);
        // a ray pointing away, and triangles naming vertices that are not there
        assert_eq!(
            pick_posed(
                Vec3::new(11.0, 0.5, 5.0),
                Vec3::Z,
                &triangles,
                &posed,
                &rest
            ),
            None
        );
        assert_eq!(
            pick_posed(
                Vec3::new(11.0, 0.5, 5.0),
                Vec3::NEG_Z,
                &[[0, 1, 99]],
                &posed,
                &rest
            ),
            None
        );
    }
}
