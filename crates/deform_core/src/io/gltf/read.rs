//! The scene graph: nodes expanded from the default scene with their transforms, each mesh
//! instance's triangle primitives appended, with bounds on the expansion checked before each
//! instance is read.

use std::path::{Path, PathBuf};

use glam::{Mat4, Quat, Vec3};
use gltf::json;
use gltf::json::mesh::{Mode, Semantic};
use gltf::json::validation::Checked;

use super::accessor::Source;
use super::{buffers, gerr};
use crate::io::{IoError, MeshData, read_bytes};

/// The most vertices a read produces (2²², 48 MiB of positions): a scene that instances its
/// meshes into more is refused before they are read. (OBJ, OFF and PLY files need no such bound:
/// every vertex they produce is in their bytes.)
pub const MAX_VERTICES: usize = 1 << 22;
/// The most triangles a read produces (2²³, 96 MiB).
pub const MAX_TRIANGLES: usize = 1 << 23;
/// The most node instances a scene expands to (2²⁰): a cyclic hierarchy, or one whose nodes share
/// children so that it grows exponentially, is refused when it reaches this.
pub const MAX_NODE_INSTANCES: usize = 1 << 20;
/// The most vertices that instancing adds (2¹⁹): the first read of a POSITION accessor is backed
/// by the file's bytes, but each further read of it (a node tree that shares a mesh, or meshes
/// and primitives that share the accessor) copies its vertices for a few bytes of JSON, and
/// everything downstream (welding, factorizations, solves) pays for each copy. Past this many
/// copied vertices, a scene is refused as a multiplication of its meshes rather than a mesh to
/// deform; so is one that reads this many more vertices than its distinct bytes hold (distinct
/// accessors over the same bytes). [`MAX_VERTICES`] still bounds the whole.
pub const MAX_INSTANCED_VERTICES: usize = 1 << 19;

/// Reads the triangle primitives of a `.gltf` or `.glb` file (external buffers resolved in its
/// folder).
pub fn read(path: &Path) -> Result<MeshData, IoError> {
    let bytes = read_bytes(path)?;
    read_slice(&bytes, path.parent())
}

/// The files beside the `.gltf` or `.glb` file `path` that it refers to (external buffers and
/// images), resolved as a read resolves them: inputs too, which no output may replace. A file
/// that cannot be parsed refers to nothing here (a read reports what is wrong with it).
pub fn external_files(path: &Path) -> Vec<PathBuf> {
    let Ok(bytes) = read_bytes(path) else {
        return Vec::new();
    };
    let Ok(gltf) = gltf::Gltf::from_slice_without_validation(&bytes) else {
        return Vec::new();
    };
    let base = path.parent().unwrap_or(Path::new(""));
    buffers::external_files(gltf.document.as_json(), base)
}

/// Reads the triangle primitives of glTF or GLB bytes; `base` is the folder relative buffer URIs
/// resolve against (without it, only self-contained files can be read).
pub fn read_slice(bytes: &[u8], base: Option<&Path>) -> Result<MeshData, IoError> {
    let gltf::Gltf { document, blob } =
        gltf::Gltf::from_slice_without_validation(bytes).map_err(|e| gerr(e.to_string()))?;
    let root = document.as_json();
    let buffers = buffers::load(root, base, blob)?;
    let source = Source {
        root,
        buffers: &buffers,
    };
    let mut data = MeshData::default();
    let mut copies = Copies {
        read: vec![false; root.accessors.len()],
        vertices: 0,
        positions: 0,
        backed: distinct_bytes(&buffers) / 12,
    };
    let scene = match root.scene {
        Some(s) => Some(s.value()),
        None => (!root.scenes.is_empty()).then_some(0),
    };
    match scene {
        Some(s) => {
            let scene = root.scenes.get(s).ok_or_else(|| {
                gerr(format!(
                    "the default scene is {s}, but the file has {} scenes",
                    root.scenes.len()
                ))
            })?;
            let mut stack: Vec<(usize, Mat4)> = scene
                .nodes
                .iter()
                .map(|n| (n.value(), Mat4::IDENTITY))
                .collect();
            let mut instances = stack.len();
            while let Some((n, parent)) = stack.pop() {
                let node = root.nodes.get(n).ok_or_else(|| {
                    gerr(format!(
                        "node {n} is referred to, but the file has {} nodes",
                        root.nodes.len()
                    ))
                })?;
                let world = parent * transform(node, n)?;
                if let Some(mesh) = node.mesh {
                    append_mesh(&source, mesh.value(), world, &mut data, &mut copies)?;
                }
                if let Some(children) = &node.children {
                    instances += children.len();
                    if instances > MAX_NODE_INSTANCES {
                        return Err(gerr(format!(
                            "the node hierarchy expands to more than {MAX_NODE_INSTANCES} node instances (cyclic, or shared children)"
                        )));
                    }
                    stack.extend(children.iter().map(|c| (c.value(), world)));
                }
            }
        }
        None => {
            for m in 0..root.meshes.len() {
                append_mesh(&source, m, Mat4::IDENTITY, &mut data, &mut copies)?;
            }
        }
    }
    if data.triangles.is_empty() {
        return Err(gerr("no triangle primitive in the file"));
    }
    Ok(data)
}

/// Node `n`'s local transform: its matrix, or translation · rotation · scale.
fn transform(node: &json::Node, n: usize) -> Result<Mat4, IoError> {
    let m = match node.matrix {
        Some(m) => Mat4::from_cols_array(&m),
        None => {
            let t = Vec3::from_array(node.translation.unwrap_or([0.0; 3]));
            let s = Vec3::from_array(node.scale.unwrap_or([1.0; 3]));
            let r = node
                .rotation
                .map_or(Quat::IDENTITY, |r| Quat::from_array(r.0));
            if r.length_squared().is_nan() || r.length_squared() <= 1e-12 {
                return Err(gerr(format!("node {n} has a zero or non-finite rotation")));
            }
            Mat4::from_scale_rotation_translation(s, r.normalize(), t)
        }
    };
    if !m.is_finite() {
        return Err(gerr(format!("node {n} has a non-finite transform")));
    }
    Ok(m)
}

/// Which POSITION accessors have been read already, and the vertices their further reads copied;
/// the vertices read in all, and how many the file's distinct bytes can hold (12 bytes each):
/// distinct accessors over the same bytes copy them as surely as one accessor read twice.
struct Copies {
    read: Vec<bool>,
    vertices: usize,
    positions: usize,
    backed: usize,
}

/// The bytes of the distinct buffers (a file that several buffers name is loaded once, and
/// counts once).
fn distinct_bytes(buffers: &[std::rc::Rc<Vec<u8>>]) -> usize {
    let mut seen = std::collections::HashSet::new();
    buffers
        .iter()
        .filter(|b| seen.insert(std::rc::Rc::as_ptr(b)))
        .map(|b| b.len())
        .sum()
}

fn append_mesh(
    source: &Source,
    m: usize,
    world: Mat4,
    data: &mut MeshData,
    copies: &mut Copies,
) -> Result<(), IoError> {
    let root = source.root;
    let mesh = root.meshes.get(m).ok_or_else(|| {
        gerr(format!(
            "a node refers to mesh {m}, but the file has {} meshes",
            root.meshes.len()
        ))
    })?;
    for (p, prim) in mesh.primitives.iter().enumerate() {
        let what = format!("mesh {m} primitive {p}");
        let mode = match prim.mode {
            Checked::Valid(mode) => mode,
            Checked::Invalid => return Err(gerr(format!("{what}: unknown mode"))),
        };
        if !matches!(
            mode,
            Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
        ) {
            continue;
        }
        let position = prim
            .attributes
            .get(&Checked::Valid(Semantic::Positions))
            .ok_or_else(|| gerr(format!("{what} has no POSITION attribute")))?
            .value();
        // the output this instance adds, from the declared counts, before anything is read
        let count = source.count(position, &what)?;
        let corners = match prim.indices {
            Some(i) => source.count(i.value(), &what)?,
            None => count,
        };
        let triangles = match mode {
            Mode::Triangles => corners / 3,
            _ => corners.saturating_sub(2),
        };
        if data.positions.len().saturating_add(count) > MAX_VERTICES
            || data.triangles.len().saturating_add(triangles) > MAX_TRIANGLES
        {
            return Err(gerr(format!(
                "{what}: the scene expands to more than {} vertices or {} triangles",
                MAX_VERTICES, MAX_TRIANGLES
            )));
        }
        // (`count` checked the accessor exists)
        copies.positions = copies.positions.saturating_add(count);
        let beyond_bytes = copies.positions.saturating_sub(copies.backed);
        if std::mem::replace(&mut copies.read[position], true) {
            copies.vertices = copies.vertices.saturating_add(count);
        }
        if copies.vertices.max(beyond_bytes) > MAX_INSTANCED_VERTICES {
            return Err(gerr(format!(
                "{what}: the scene instances its meshes again and again: it expands to more than {MAX_INSTANCED_VERTICES} vertices copied from earlier instances or from the same bytes"
            )));
        }
        let positions = source.read_vec3(position, &what)?;
        let indices: Vec<u32> = match prim.indices {
            Some(i) => source.read_indices(i.value(), &what)?,
            None => (0..count as u32).collect(),
        };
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
        data.positions
            .extend(positions.iter().map(|p| world.transform_point3(*p)));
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
            _ => {
                for k in 2..indices.len() {
                    push(indices[0], indices[k - 1], indices[k]);
                }
            }
        }
    }
    Ok(())
}
