//! Writing one mesh as glTF 2.0 or GLB: positions, normals, 32-bit indices and optional named
//! morph targets (position and normal deltas, names in `extras.targetNames` as Bevy and Blender
//! read them).

use std::fmt::Write as _;
use std::path::Path;

use glam::Vec3;

use super::gerr;
use crate::io::IoError;
use crate::mesh::vertex_normals;

/// A named morph target: per-vertex positions of the pose (not deltas), #V.
#[derive(Debug, Clone, PartialEq)]
pub struct MorphTarget {
    /// Name, stored in `mesh.extras.targetNames`.
    pub name: String,
    /// Absolute positions of the pose.
    pub positions: Vec<Vec3>,
}

/// The most bytes a GLB holds: its header's lengths are 32-bit.
pub const MAX_GLB_BYTES: u64 = u32::MAX as u64;

/// The bytes of the binary buffer [`to_bytes`] writes for a mesh of `vertices` and `triangles`
/// with `targets` morph targets (positions and normals of the mesh and of each target, and the
/// indices): a GLB is larger by its JSON and headers. Lets a caller refuse a bake that a GLB
/// cannot hold before computing it.
pub fn buffer_bytes(vertices: usize, triangles: usize, targets: usize) -> u64 {
    let vertices = vertices as u64;
    24u64
        .saturating_mul(vertices)
        .saturating_mul(1 + targets as u64)
        .saturating_add(12u64.saturating_mul(triangles as u64))
}

/// Serialises one mesh, with optional morph targets, as GLB (`.glb` path) or glTF with an
/// embedded buffer (`.gltf` path); any other extension is refused, as are positions that are not
/// finite and a GLB over [`MAX_GLB_BYTES`] (checked before the buffer is built).
pub fn to_bytes(
    path: &Path,
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    targets: &[MorphTarget],
) -> Result<Vec<u8>, IoError> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    if !ext.eq_ignore_ascii_case("glb") && !ext.eq_ignore_ascii_case("gltf") {
        return Err(IoError::UnsupportedFormat {
            path: path.to_owned(),
        });
    }
    let too_large = |bytes: u64| IoError::TooLarge {
        path: path.to_owned(),
        bytes,
        limit: MAX_GLB_BYTES,
    };
    let glb = ext.eq_ignore_ascii_case("glb");
    let bin_bytes = buffer_bytes(positions.len(), triangles.len(), targets.len());
    if glb && bin_bytes > MAX_GLB_BYTES {
        return Err(too_large(bin_bytes));
    }
    crate::io::check_finite(path, "the mesh's", positions)?;
    for t in targets {
        crate::io::check_finite(path, &format!("morph target `{}`'s", t.name), &t.positions)?;
        if t.positions.len() != positions.len() {
            return Err(gerr(format!(
                "morph target `{}` has {} positions, the mesh {}",
                t.name,
                t.positions.len(),
                positions.len()
            )));
        }
    }
    let mut bin: Vec<u8> = Vec::new();
    let mut views = String::new();
    let mut accessors = String::new();
    let mut n_acc = 0usize;
    let mut add_vec3 = |bin: &mut Vec<u8>, data: &[Vec3], with_bounds: bool| -> usize {
        let offset = bin.len();
        for p in data {
            for c in p.to_array() {
                bin.extend(c.to_le_bytes());
            }
        }
        let (lo, hi) = crate::mesh::bounding_box(data);
        let _ = write!(
            views,
            "{}{{\"buffer\":0,\"byteOffset\":{offset},\"byteLength\":{},\"target\":34962}}",
            if n_acc > 0 { "," } else { "" },
            data.len() * 12
        );
        let bounds = if with_bounds {
            format!(
                ",\"min\":[{},{},{}],\"max\":[{},{},{}]",
                lo.x, lo.y, lo.z, hi.x, hi.y, hi.z
            )
        } else {
            String::new()
        };
        let _ = write!(
            accessors,
            "{}{{\"bufferView\":{n_acc},\"componentType\":5126,\"count\":{},\"type\":\"VEC3\"{bounds}}}",
            if n_acc > 0 { "," } else { "" },
            data.len()
        );
        n_acc += 1;
        n_acc - 1
    };
    let normals = vertex_normals(positions, triangles);
    let pos_acc = add_vec3(&mut bin, positions, true);
    let nrm_acc = add_vec3(&mut bin, &normals, false);
    let mut target_json = Vec::new();
    for t in targets {
        let dp: Vec<Vec3> = t
            .positions
            .iter()
            .zip(positions)
            .map(|(a, b)| *a - *b)
            .collect();
        let tn = vertex_normals(&t.positions, triangles);
        let dn: Vec<Vec3> = tn.iter().zip(&normals).map(|(a, b)| *a - *b).collect();
        let a = add_vec3(&mut bin, &dp, true);
        let b = add_vec3(&mut bin, &dn, false);
        target_json.push(format!("{{\"POSITION\":{a},\"NORMAL\":{b}}}"));
    }
    let idx_offset = bin.len();
    for t in triangles {
        for i in t {
            bin.extend(i.to_le_bytes());
        }
    }
    let _ = write!(
        views,
        ",{{\"buffer\":0,\"byteOffset\":{idx_offset},\"byteLength\":{},\"target\":34963}}",
        triangles.len() * 12
    );
    let idx_acc = n_acc;
    let _ = write!(
        accessors,
        ",{{\"bufferView\":{idx_acc},\"componentType\":5125,\"count\":{},\"type\":\"SCALAR\"}}",
        triangles.len() * 3
    );
    let targets_part = if targets.is_empty() {
        String::new()
    } else {
        format!(",\"targets\":[{}]", target_json.join(","))
    };
    let mesh_extra = if targets.is_empty() {
        String::new()
    } else {
        let names: Vec<String> = targets.iter().map(|t| json_string(&t.name)).collect();
        let weights = vec!["0"; targets.len()].join(",");
        format!(
            ",\"weights\":[{weights}],\"extras\":{{\"targetNames\":[{}]}}",
            names.join(",")
        )
    };
    let buffer = if glb {
        format!("{{\"byteLength\":{}}}", bin.len())
    } else {
        format!(
            "{{\"byteLength\":{},\"uri\":\"data:application/octet-stream;base64,{}\"}}",
            bin.len(),
            super::base64::encode(&bin)
        )
    };
    let json = format!(
        "{{\"asset\":{{\"version\":\"2.0\",\"generator\":\"deform_core\"}},\"scene\":0,\"scenes\":[{{\"nodes\":[0]}}],\"nodes\":[{{\"mesh\":0}}],\"meshes\":[{{\"primitives\":[{{\"attributes\":{{\"POSITION\":{pos_acc},\"NORMAL\":{nrm_acc}}},\"indices\":{idx_acc},\"mode\":4{targets_part}}}]{mesh_extra}}}],\"buffers\":[{buffer}],\"bufferViews\":[{views}],\"accessors\":[{accessors}]}}"
    );
    if !glb {
        return Ok(json.into_bytes());
    }
    let mut json = json.into_bytes();
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let total = 12 + 8 + json.len() + 8 + bin.len();
    if total as u64 > MAX_GLB_BYTES {
        return Err(too_large(total as u64));
    }
    let mut out = Vec::with_capacity(total);
    out.extend(b"glTF");
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((json.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(&json);
    out.extend((bin.len() as u32).to_le_bytes());
    out.extend(b"BIN\0");
    out.extend(&bin);
    Ok(out)
}

/// Writes a mesh with morph targets to `path` (`.glb` or `.gltf`; see [`to_bytes`]).
pub fn write_with_targets(
    path: &Path,
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    targets: &[MorphTarget],
) -> Result<(), IoError> {
    let bytes = to_bytes(path, positions, triangles, targets)?;
    crate::io::write_atomically(path, &bytes)
}

fn json_string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => {
                let _ = write!(out, "\\u{:04x}", c as u32);
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::gltf::read_slice;

    #[test]
    fn glb_and_gltf_round_trip_with_targets() {
        let p = vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z];
        let t = vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
        let pose = MorphTarget {
            name: "up \"quoted\"".into(),
            positions: p.iter().map(|v| *v + Vec3::Y).collect(),
        };
        for name in ["m.glb", "m.gltf"] {
            let bytes = to_bytes(Path::new(name), &p, &t, std::slice::from_ref(&pose)).unwrap();
            let d = read_slice(&bytes, None).unwrap();
            assert_eq!(d.positions, p, "{name}");
            assert_eq!(d.triangles, t);
            let g = gltf::Gltf::from_slice(&bytes).unwrap();
            let prim = g.meshes().next().unwrap().primitives().next().unwrap();
            assert_eq!(prim.morph_targets().count(), 1);
        }
    }

    #[test]
    fn garbage_is_an_error() {
        assert!(read_slice(b"not gltf", None).is_err());
        assert!(read_slice(b"glTF\x02\x00\x00\x00\x10\x00\x00\x00", None).is_err());
    }
}
