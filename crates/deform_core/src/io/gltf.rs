//! glTF 2.0 / GLB through the `gltf` crate.
//!
//! Reading gathers every triangle primitive (`TRIANGLES`, `TRIANGLE_STRIP`, `TRIANGLE_FAN`,
//! indexed or not) of the default scene (or the first scene; or every mesh when there is no
//! scene), with node transforms applied, into one vertex list in traversal order. Points and
//! lines are skipped. Writing produces one mesh with positions, normals, 32-bit indices and
//! optional named morph targets (position and normal deltas, names in `extras.targetNames` as
//! Bevy and Blender read them).

use std::fmt::Write as _;
use std::path::Path;

use glam::{Mat4, Vec3};

use super::{IoError, MeshData, read_bytes};
use crate::mesh::vertex_normals;

fn gerr(message: impl Into<String>) -> IoError {
    IoError::Gltf(message.into())
}

/// Reads the triangle primitives of a `.gltf` or `.glb` file.
pub fn read(path: &Path) -> Result<MeshData, IoError> {
    let bytes = read_bytes(path)?;
    let base = path.parent();
    read_slice(&bytes, base)
}

/// Reads the triangle primitives of glTF or GLB bytes; `base` resolves relative buffer URIs.
pub fn read_slice(bytes: &[u8], base: Option<&Path>) -> Result<MeshData, IoError> {
    let gltf::Gltf { document, blob } =
        gltf::Gltf::from_slice(bytes).map_err(|e| gerr(e.to_string()))?;
    let buffers =
        gltf::import_buffers(&document, base, blob).map_err(|e| gerr(format!("buffers: {e}")))?;
    let mut data = MeshData::default();
    let scene = document
        .default_scene()
        .or_else(|| document.scenes().next());
    match scene {
        Some(scene) => {
            let mut stack: Vec<(gltf::Node, Mat4)> =
                scene.nodes().map(|n| (n, Mat4::IDENTITY)).collect();
            let mut visited = 0usize;
            while let Some((node, parent)) = stack.pop() {
                visited += 1;
                if visited > 1_000_000 {
                    return Err(gerr("node hierarchy too deep or cyclic"));
                }
                let world = parent * Mat4::from_cols_array_2d(&node.transform().matrix());
                if let Some(mesh) = node.mesh() {
                    append_mesh(&mesh, world, &buffers, &mut data)?;
                }
                stack.extend(node.children().map(|c| (c, world)));
            }
        }
        None => {
            for mesh in document.meshes() {
                append_mesh(&mesh, Mat4::IDENTITY, &buffers, &mut data)?;
            }
        }
    }
    if data.triangles.is_empty() {
        return Err(gerr("no triangle primitive in the file"));
    }
    Ok(data)
}

fn append_mesh(
    mesh: &gltf::Mesh,
    world: Mat4,
    buffers: &[gltf::buffer::Data],
    data: &mut MeshData,
) -> Result<(), IoError> {
    use gltf::mesh::Mode;
    for prim in mesh.primitives() {
        let mode = prim.mode();
        if !matches!(
            mode,
            Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
        ) {
            continue;
        }
        let what = format!("mesh {} primitive {}", mesh.index(), prim.index());
        // the gltf crate slices buffers by the accessor's declared ranges; a file whose ranges do
        // not fit its buffers would panic there, so that is caught and reported
        let read = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
            let positions: Option<Vec<[f32; 3]>> = reader.read_positions().map(|it| it.collect());
            let indices: Option<Vec<u32>> = reader.read_indices().map(|it| it.into_u32().collect());
            (positions, indices)
        }))
        .map_err(|_| {
            gerr(format!(
                "{what}: an accessor's byte range does not fit its buffer"
            ))
        })?;
        let (positions, indices) = read;
        let positions =
            positions.ok_or_else(|| gerr(format!("{what} has no POSITION attribute")))?;
        let count = positions.len();
        let indices: Vec<u32> = indices.unwrap_or_else(|| (0..count as u32).collect());
        if let Some((k, &i)) = indices
            .iter()
            .enumerate()
            .find(|&(_, &i)| i as usize >= count)
        {
            return Err(gerr(format!(
                "{what}: index accessor entry {k} is {i}, but the POSITION accessor has {count} entries"
            )));
        }
        let base = data.positions.len() as u32;
        let flip = world.determinant() < 0.0;
        data.positions.extend(
            positions
                .iter()
                .map(|p| world.transform_point3(Vec3::from_array(*p))),
        );
        let mut push = |a: u32, b: u32, c: u32| {
            let t = if flip { [a, c, b] } else { [a, b, c] };
            data.triangles.push(t.map(|i| base + i));
        };
        match mode {
            Mode::Triangles => indices.chunks_exact(3).for_each(|t| push(t[0], t[1], t[2])),
            Mode::TriangleStrip => {
                for k in 2..indices.len() {
                    let (a, b, c) = (indices[k - 2], indices[k - 1], indices[k]);
                    if k % 2 == 0 {
                        push(a, b, c)
                    } else {
                        push(b, a, c)
                    }
                }
            }
            Mode::TriangleFan => {
                for k in 2..indices.len() {
                    push(indices[0], indices[k - 1], indices[k]);
                }
            }
            _ => unreachable!("filtered above"),
        }
    }
    Ok(())
}

/// A named morph target: per-vertex positions of the pose (not deltas), #V.
#[derive(Debug, Clone, PartialEq)]
pub struct MorphTarget {
    /// Name, stored in `mesh.extras.targetNames`.
    pub name: String,
    /// Absolute positions of the pose.
    pub positions: Vec<Vec3>,
}

/// Serialises one mesh, with optional morph targets, as GLB (`.glb` path) or glTF with an
/// embedded buffer (any other path).
pub fn to_bytes(
    path: &Path,
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    targets: &[MorphTarget],
) -> Result<Vec<u8>, IoError> {
    for t in targets {
        if t.positions.len() != positions.len() {
            return Err(gerr(format!(
                "morph target `{}` has {} positions, the mesh {}",
                t.name,
                t.positions.len(),
                positions.len()
            )));
        }
    }
    let glb = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("glb"));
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
            base64(&bin)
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

/// Writes a mesh with morph targets to `path` (`.glb` or `.gltf`).
pub fn write_with_targets(
    path: &Path,
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    targets: &[MorphTarget],
) -> Result<(), IoError> {
    let bytes = to_bytes(path, positions, triangles, targets)?;
    super::write_atomically(path, &bytes)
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

fn base64(bytes: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            *chunk.get(1).unwrap_or(&0),
            *chunk.get(2).unwrap_or(&0),
        ];
        let v = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(T[(v >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn base64_matches_rfc4648() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
    }

    #[test]
    fn garbage_is_an_error() {
        assert!(read_slice(b"not gltf", None).is_err());
        assert!(read_slice(b"glTF\x02\x00\x00\x00\x10\x00\x00\x00", None).is_err());
    }
}
