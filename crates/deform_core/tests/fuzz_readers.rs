//! Seeded mutation fuzzing of every reader, on stable Rust: each reader gets mutations of a file
//! the repository ships (or one written from a bundled mesh; for GLB also its JSON chunk, repacked), and must return `Ok` or a typed
//! error: never panic, never hang. PLY and glTF also get mutations of their structure rather
//! than their bytes (element counts, elements without properties and property lists; node trees,
//! buffer lists, buffer views and accessor counts), so that counts and expansions the bytes do not
//! back are searched, not only listed. `DEFORM_FUZZ_CASES` sets the cases per reader (default 400)
//! and `DEFORM_FUZZ_SEED` the first seed; the summary line gives the counts.

mod common;

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::{assets, fixtures};
use deform_core::correspondence::{Correspondence, parse_markers};
use deform_core::glam::Vec3;
use deform_core::io;
use deform_core::transfer_recipe::TransferRecipe;

/// xorshift64*: small, seeded, and the same on every machine.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Numbers that break readers: counts, indices and coordinates at their edges.
const NUMBERS: &[&str] = &[
    "0",
    "-1",
    "1",
    "2",
    "3",
    "255",
    "65535",
    "4294967295",
    "4294967296",
    "4000000000",
    "18446744073709551615",
    "99999999999999999999",
    "1e39",
    "-1e39",
    "nan",
    "inf",
    "1e-45",
    "7",
];

/// One mutation of `seed`: byte flips, interesting bytes, insertions, deletions, duplicated
/// ranges, or (in text) a number, or a JSON member's integer value, replaced by one of
/// [`NUMBERS`]. `same_length` keeps the length
/// (binary containers with length fields).
fn mutate(seed: &[u8], rng: &mut Rng, same_length: bool) -> Vec<u8> {
    let mut b = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let n = b.len().max(1);
        match rng.below(if same_length { 3 } else { 8 }) {
            0 => {
                let i = rng.below(n);
                if let Some(x) = b.get_mut(i) {
                    *x ^= 1 << rng.below(8);
                }
            }
            1 => {
                let i = rng.below(n);
                let v = [
                    0u8, 0xff, 0x7f, 0x80, b'9', b'-', b'.', b'e', b'\n', b'{', b'"', b'0',
                ];
                if let Some(x) = b.get_mut(i) {
                    *x = v[rng.below(v.len())];
                }
            }
            2 => {
                // a digit changed in place (indices and counts in JSON and text)
                let digits: Vec<usize> = (0..b.len()).filter(|&i| b[i].is_ascii_digit()).collect();
                if !digits.is_empty() {
                    let i = digits[rng.below(digits.len())];
                    b[i] = b'0' + rng.below(10) as u8;
                }
            }
            3 => {
                let i = rng.below(n);
                let len = 1 + rng.below(16);
                let end = (i + len).min(b.len());
                if i < end {
                    b.drain(i..end);
                }
            }
            4 => {
                let i = rng.below(n + 1).min(b.len());
                let j = rng.below(n);
                let len = (1 + rng.below(64)).min(b.len().saturating_sub(j));
                let chunk: Vec<u8> = b[j..j + len].to_vec();
                b.splice(i..i, chunk);
            }
            5 => {
                let i = rng.below(n + 1).min(b.len());
                let len = rng.below(8);
                let junk: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
                b.splice(i..i, junk);
            }
            // a JSON member's integer value (an index or a count) replaced
            6 => replace_number(&mut b, rng, |b, i| i > 0 && b[i - 1] == b':'),
            // a whole number replaced
            _ => replace_number(&mut b, rng, |b, i| i == 0 || !b[i - 1].is_ascii_digit()),
        }
    }
    b
}

/// Replaces one run of digits, among those whose first digit `i` passes `starts(b, i)`, by one of
/// [`NUMBERS`].
fn replace_number(b: &mut Vec<u8>, rng: &mut Rng, starts: impl Fn(&[u8], usize) -> bool) {
    let candidates: Vec<usize> = (0..b.len())
        .filter(|&i| b[i].is_ascii_digit() && starts(b, i))
        .collect();
    if candidates.is_empty() {
        return;
    }
    let i = candidates[rng.below(candidates.len())];
    let end = (i..b.len())
        .find(|&k| !b[k].is_ascii_digit())
        .unwrap_or(b.len());
    let with = NUMBERS[rng.below(NUMBERS.len())].as_bytes().to_vec();
    b.splice(i..end, with);
}

/// A bundled mesh small enough to fuzz quickly: a box bar.
fn small_mesh() -> (Vec<Vec3>, Vec<[u32; 3]>) {
    let m = deform_core::shapes::box_bar(2, 2);
    (m.positions().to_vec(), m.triangles().to_vec())
}

fn off_text(p: &[Vec3], t: &[[u32; 3]]) -> String {
    let mut s = format!("OFF\n{} {} 0\n", p.len(), t.len());
    p.iter()
        .for_each(|v| s += &format!("{} {} {}\n", v.x, v.y, v.z));
    t.iter()
        .for_each(|f| s += &format!("3 {} {} {}\n", f[0], f[1], f[2]));
    s
}

fn ply(p: &[Vec3], t: &[[u32; 3]], binary: bool) -> Vec<u8> {
    let format = if binary {
        "binary_little_endian"
    } else {
        "ascii"
    };
    let mut out = format!(
        "ply\nformat {format} 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        p.len(),
        t.len()
    )
    .into_bytes();
    for v in p {
        if binary {
            v.to_array()
                .iter()
                .for_each(|c| out.extend(c.to_le_bytes()));
        } else {
            out.extend(format!("{} {} {}\n", v.x, v.y, v.z).bytes());
        }
    }
    for f in t {
        if binary {
            out.push(3);
            f.iter().for_each(|i| out.extend((*i as i32).to_le_bytes()));
        } else {
            out.extend(format!("3 {} {} {}\n", f[0], f[1], f[2]).bytes());
        }
    }
    out
}

/// A GLB's JSON chunk and the rest of the file after it.
fn split_glb(glb: &[u8]) -> (Vec<u8>, Vec<u8>) {
    let json_len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    (
        glb[20..20 + json_len].to_vec(),
        glb[20 + json_len..].to_vec(),
    )
}

/// A GLB from a (mutated) JSON chunk and the rest, with its lengths set right, so mutations
/// reach the JSON parser and the checks after it rather than the container's header check.
fn pack_glb(json: &[u8], rest: &[u8]) -> Vec<u8> {
    let mut json = json.to_vec();
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    let total = 12 + 8 + json.len() + rest.len();
    let mut out = b"glTF".to_vec();
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((json.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(&json);
    out.extend(rest);
    out
}

/// A PLY's header, element by element (name, count, property lines), and its body.
struct PlyParts {
    format: String,
    elements: Vec<(String, String, Vec<String>)>,
    body: Vec<u8>,
}

impl PlyParts {
    fn parse(bytes: &[u8]) -> Self {
        let end = bytes
            .windows(11)
            .position(|w| w == b"end_header\n")
            .expect("a PLY header")
            + 11;
        let header = std::str::from_utf8(&bytes[..end]).unwrap();
        let mut parts = PlyParts {
            format: String::new(),
            elements: Vec::new(),
            body: bytes[end..].to_vec(),
        };
        for line in header.lines() {
            let t: Vec<&str> = line.split_whitespace().collect();
            match t.as_slice() {
                ["format", ..] => parts.format = line.to_owned(),
                ["element", name, count] => {
                    parts
                        .elements
                        .push((name.to_string(), count.to_string(), Vec::new()))
                }
                ["property", ..] => parts.elements.last_mut().unwrap().2.push(line.to_owned()),
                _ => {}
            }
        }
        parts
    }

    fn bytes(&self) -> Vec<u8> {
        let mut out = format!("ply\n{}\n", self.format);
        for (name, count, properties) in &self.elements {
            out += &format!("element {name} {count}\n");
            for p in properties {
                out += p;
                out.push('\n');
            }
        }
        out += "end_header\n";
        let mut out = out.into_bytes();
        out.extend(&self.body);
        out
    }
}

/// Counts that break structure: empty, one, past 32 bits, the largest.
const COUNTS: &[&str] = &[
    "0",
    "1",
    "2",
    "3",
    "7",
    "255",
    "65536",
    "4294967296",
    "1000000000",
    "18446744073709551615",
];

/// Types a PLY property may have (and one it may not).
const PLY_TYPES: &[&str] = &[
    "char", "uchar", "short", "ushort", "int", "uint", "float", "double", "int64",
];

/// A mutation of a PLY's structure rather than its bytes: element counts, elements without
/// properties, properties and lists added, removed or retyped, elements repeated, reordered or
/// dropped, and the body cut or doubled; so that counts the body cannot back are searched.
fn mutate_ply_structure(seed: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut ply = PlyParts::parse(seed);
    for _ in 0..1 + rng.below(3) {
        let n = ply.elements.len();
        let e = rng.below(n);
        match rng.below(9) {
            0 | 1 => ply.elements[e].1 = COUNTS[rng.below(COUNTS.len())].to_owned(),
            2 => {
                let at = rng.below(n + 1);
                let count = COUNTS[rng.below(COUNTS.len())].to_owned();
                ply.elements.insert(at, ("empty".into(), count, Vec::new()));
            }
            3 => {
                let ty = PLY_TYPES[rng.below(PLY_TYPES.len())];
                let at = rng.below(ply.elements[e].2.len() + 1);
                ply.elements[e].2.insert(at, format!("property {ty} extra"));
            }
            4 => {
                let (ct, it) = (
                    PLY_TYPES[rng.below(PLY_TYPES.len())],
                    PLY_TYPES[rng.below(PLY_TYPES.len())],
                );
                let name = ["vertex_indices", "vertex_index", "other"][rng.below(3)];
                let at = rng.below(ply.elements[e].2.len() + 1);
                ply.elements[e]
                    .2
                    .insert(at, format!("property list {ct} {it} {name}"));
            }
            5 => {
                let props = &mut ply.elements[e].2;
                if !props.is_empty() {
                    props.remove(rng.below(props.len()));
                }
            }
            6 => {
                let copy = ply.elements[e].clone();
                ply.elements.insert(rng.below(n + 1), copy);
            }
            7 => {
                let other = rng.below(n);
                ply.elements.swap(e, other);
            }
            _ => match rng.below(3) {
                0 => {
                    let keep = rng.below(ply.body.len() + 1);
                    ply.body.truncate(keep);
                }
                1 => {
                    let copy = ply.body.clone();
                    ply.body.extend(copy);
                }
                _ => {
                    ply.elements.remove(e);
                }
            },
        }
        if ply.elements.is_empty() {
            break;
        }
    }
    ply.bytes()
}

/// A glTF document's structure, as far as the reader looks: buffers, buffer views, accessors,
/// meshes' primitives, nodes and the scene's root nodes.
#[derive(Clone)]
struct GltfParts {
    /// `(byteLength, uri)`: `None` for the GLB binary chunk, `"data"` for the bytes as a data URI.
    buffers: Vec<(u64, Option<String>)>,
    /// `(buffer, byteOffset, byteLength, byteStride)`.
    views: Vec<(usize, u64, u64, Option<u64>)>,
    /// `(bufferView, byteOffset, count, componentType, type)`.
    accessors: Vec<(Option<usize>, u64, u64, u32, &'static str)>,
    /// Per mesh, its primitives: `(POSITION accessor, indices accessor, mode)`.
    meshes: Vec<Vec<(usize, Option<usize>, u32)>>,
    /// `(mesh, children)`.
    nodes: Vec<(Option<usize>, Vec<usize>)>,
    roots: Vec<usize>,
}

impl GltfParts {
    /// The structure `io::gltf::to_bytes` writes for `p`, `t` (and its buffer's bytes): one
    /// buffer, as a data URI, views and accessors for positions, normals and indices, one mesh
    /// and one node.
    fn of(p: &[Vec3], t: &[[u32; 3]]) -> (Self, Vec<u8>) {
        let mut bin = Vec::new();
        let normals = deform_core::mesh::vertex_normals(p, t);
        for v in p.iter().chain(&normals) {
            v.to_array()
                .iter()
                .for_each(|c| bin.extend(c.to_le_bytes()));
        }
        t.iter().flatten().for_each(|i| bin.extend(i.to_le_bytes()));
        let (nv, nt) = (p.len() as u64, t.len() as u64);
        let parts = GltfParts {
            buffers: vec![(bin.len() as u64, Some("data".into()))],
            views: vec![
                (0, 0, 12 * nv, None),
                (0, 12 * nv, 12 * nv, None),
                (0, 24 * nv, 12 * nt, None),
            ],
            accessors: vec![
                (Some(0), 0, nv, 5126, "VEC3"),
                (Some(1), 0, nv, 5126, "VEC3"),
                (Some(2), 0, 3 * nt, 5125, "SCALAR"),
            ],
            meshes: vec![vec![(0, Some(2), 4)]],
            nodes: vec![(Some(0), Vec::new())],
            roots: vec![0],
        };
        (parts, bin)
    }

    fn json(&self, data_uri: &str) -> String {
        let list = |items: Vec<String>| items.join(",");
        let buffers = list(
            self.buffers
                .iter()
                .map(|(len, uri)| match uri {
                    None => format!("{{\"byteLength\":{len}}}"),
                    Some(u) if u == "data" => {
                        format!("{{\"byteLength\":{len},\"uri\":\"{data_uri}\"}}")
                    }
                    Some(u) => format!("{{\"byteLength\":{len},\"uri\":\"{u}\"}}"),
                })
                .collect(),
        );
        let views = list(
            self.views
                .iter()
                .map(|(b, off, len, stride)| {
                    let stride = stride.map_or(String::new(), |s| format!(",\"byteStride\":{s}"));
                    format!("{{\"buffer\":{b},\"byteOffset\":{off},\"byteLength\":{len}{stride}}}")
                })
                .collect(),
        );
        let accessors = list(
            self.accessors
                .iter()
                .map(|(v, off, count, ct, ty)| {
                    let view = v.map_or(String::new(), |v| format!("\"bufferView\":{v},"));
                    format!("{{{view}\"byteOffset\":{off},\"count\":{count},\"componentType\":{ct},\"type\":\"{ty}\"}}")
                })
                .collect(),
        );
        let meshes = list(
            self.meshes
                .iter()
                .map(|prims| {
                    let prims = list(
                        prims
                            .iter()
                            .map(|(pos, idx, mode)| {
                                let idx =
                                    idx.map_or(String::new(), |i| format!(",\"indices\":{i}"));
                                format!(
                                    "{{\"attributes\":{{\"POSITION\":{pos}}}{idx},\"mode\":{mode}}}"
                                )
                            })
                            .collect(),
                    );
                    format!("{{\"primitives\":[{prims}]}}")
                })
                .collect(),
        );
        let nodes = list(
            self.nodes
                .iter()
                .map(|(mesh, children)| {
                    let mut fields = Vec::new();
                    if let Some(m) = mesh {
                        fields.push(format!("\"mesh\":{m}"));
                    }
                    if !children.is_empty() {
                        let c: Vec<String> = children.iter().map(|c| c.to_string()).collect();
                        fields.push(format!("\"children\":[{}]", c.join(",")));
                    }
                    format!("{{{}}}", fields.join(","))
                })
                .collect(),
        );
        let roots: Vec<String> = self.roots.iter().map(|r| r.to_string()).collect();
        format!(
            "{{\"asset\":{{\"version\":\"2.0\"}},\"scene\":0,\"scenes\":[{{\"nodes\":[{}]}}],\"nodes\":[{nodes}],\"meshes\":[{meshes}],\"buffers\":[{buffers}],\"bufferViews\":[{views}],\"accessors\":[{accessors}]}}",
            roots.join(",")
        )
    }
}

/// A count from [`COUNTS`], as a number.
fn count(rng: &mut Rng) -> u64 {
    COUNTS[rng.below(COUNTS.len())].parse().unwrap()
}

/// A mutation of a glTF document's structure: node trees (shared children, doubling chains,
/// cycles, many instances of a mesh), buffer lists (one buffer listed many times, lengths,
/// missing chunks, external files), buffer views and accessors (offsets, lengths, strides,
/// counts, component types), and primitives (modes, indices); written as glTF with an embedded
/// buffer or as GLB, so that expansions and counts the bytes cannot back are searched.
fn mutate_gltf_structure(parts: &GltfParts, bin: &[u8], rng: &mut Rng) -> (Vec<u8>, bool) {
    let mut g = parts.clone();
    for _ in 0..1 + rng.below(4) {
        let nodes = g.nodes.len();
        match rng.below(12) {
            // a node whose children repeat one node: instances double level by level
            0 => {
                let child = rng.below(nodes);
                let times = 1 + rng.below(3);
                g.nodes.push((None, vec![child; times + 1]));
                g.roots = vec![g.nodes.len() - 1];
            }
            // a chain of doubling nodes
            1 => {
                let depth = 1 + rng.below(24);
                let mut below = rng.below(nodes);
                for _ in 0..depth {
                    g.nodes.push((None, vec![below, below]));
                    below = g.nodes.len() - 1;
                }
                g.roots = vec![below];
            }
            // a cycle
            2 => {
                let (a, b) = (rng.below(nodes), rng.below(nodes));
                g.nodes[a].1.push(b);
                g.nodes[b].1.push(a);
            }
            // a mesh instanced by many nodes
            3 => {
                let n = [2usize, 100, 4000, 70_000][rng.below(4)];
                let first = g.nodes.len();
                g.nodes.extend((0..n).map(|_| (Some(0), Vec::new())));
                g.nodes.push((None, (first..first + n).collect()));
                g.roots = vec![g.nodes.len() - 1];
            }
            // a dangling reference: node, mesh, root
            4 => match rng.below(3) {
                0 => g.nodes[rng.below(nodes)].1.push(nodes + rng.below(5)),
                1 => g.nodes[rng.below(nodes)].0 = Some(g.meshes.len() + rng.below(3)),
                _ => g.roots.push(nodes + rng.below(3)),
            },
            // one buffer listed many times, in the file's own form or as a data URI
            5 => {
                let times = [2usize, 50, 1000][rng.below(3)];
                let form = if rng.below(2) == 0 {
                    None
                } else {
                    Some("data".to_owned())
                };
                for _ in 0..times {
                    g.buffers.push((bin.len() as u64, form.clone()));
                }
                let b = rng.below(g.buffers.len());
                for v in &mut g.views {
                    if rng.below(2) == 0 {
                        v.0 = b;
                    }
                }
            }
            // a buffer's length, or where its bytes are
            6 => {
                let b = rng.below(g.buffers.len());
                match rng.below(4) {
                    0 => g.buffers[b].0 = count(rng),
                    1 => g.buffers[b].1 = Some("data".into()),
                    2 => {
                        g.buffers[b].1 =
                            Some(["m.bin", "/dev/zero", "../x.bin", "%zz"][rng.below(4)].into())
                    }
                    _ => g.buffers[b].1 = None,
                }
            }
            // a view's offset, length, stride or buffer
            7 => {
                let v = rng.below(g.views.len());
                match rng.below(4) {
                    0 => g.views[v].1 = count(rng),
                    1 => g.views[v].2 = count(rng),
                    2 => g.views[v].3 = Some([0u64, 1, 4, 12, 252, 65536][rng.below(6)]),
                    _ => g.views[v].0 = rng.below(g.buffers.len() + 2),
                }
            }
            // an accessor's count, offset, view, component type or type
            8 | 9 => {
                let a = rng.below(g.accessors.len());
                match rng.below(5) {
                    0 | 1 => g.accessors[a].2 = count(rng),
                    2 => g.accessors[a].1 = count(rng),
                    3 => {
                        g.accessors[a].0 =
                            [None, Some(0), Some(2), Some(g.views.len())][rng.below(4)]
                    }
                    _ => {
                        g.accessors[a].3 = [5120, 5121, 5122, 5123, 5125, 5126, 1][rng.below(7)];
                        g.accessors[a].4 = ["SCALAR", "VEC2", "VEC3", "VEC4", "MAT4"][rng.below(5)];
                    }
                }
            }
            // a primitive's mode, indices or positions
            10 => {
                let m = rng.below(g.meshes.len());
                let p = rng.below(g.meshes[m].len());
                let prim = &mut g.meshes[m][p];
                match rng.below(3) {
                    0 => prim.2 = [0u32, 1, 3, 4, 5, 6, 7][rng.below(7)],
                    1 => prim.1 = [None, Some(2), Some(0), Some(g.accessors.len())][rng.below(4)],
                    _ => prim.0 = rng.below(g.accessors.len() + 1),
                }
            }
            // more primitives or meshes
            _ => {
                let prim = g.meshes[0][0];
                if rng.below(2) == 0 {
                    g.meshes[0].extend(std::iter::repeat_n(prim, 1 + rng.below(8)));
                } else {
                    g.meshes.push(vec![prim]);
                    g.nodes[0].0 = Some(g.meshes.len() - 1);
                }
            }
        }
    }
    let data_uri = format!(
        "data:application/octet-stream;base64,{}",
        encode_base64(bin)
    );
    let glb = g.buffers.iter().any(|b| b.1.is_none());
    let json = g.json(&data_uri);
    if glb {
        let mut rest = Vec::new();
        let mut chunk = bin.to_vec();
        while !chunk.len().is_multiple_of(4) {
            chunk.push(0);
        }
        rest.extend((chunk.len() as u32).to_le_bytes());
        rest.extend(b"BIN\0");
        rest.extend(&chunk);
        (pack_glb(json.as_bytes(), &rest), true)
    } else {
        (json.into_bytes(), false)
    }
}

fn encode_base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::new();
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            *chunk.get(1).unwrap_or(&0),
            *chunk.get(2).unwrap_or(&0),
        ];
        let v = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(ALPHABET[(v >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// What is fuzzed: a name, the seed bytes, how a case is made from them, and the reader.
type Reader = Box<dyn Fn(&[u8]) -> bool>;
type Mutator = Box<dyn Fn(&[u8], &mut Rng) -> Vec<u8>>;

/// Byte-level mutations ([`mutate`]), keeping the length or not.
fn bytes(same_length: bool) -> Mutator {
    Box::new(move |seed: &[u8], rng: &mut Rng| mutate(seed, rng, same_length))
}

fn targets() -> Vec<(&'static str, Vec<u8>, Mutator, Reader)> {
    let (p, t) = small_mesh();
    let mesh = |name: &'static str| -> Reader {
        Box::new(move |b: &[u8]| io::read_mesh_bytes(b, name.as_ref()).is_ok())
    };
    let target = deform_core::TriMesh::new(p.clone(), t.clone()).unwrap();
    let mut correspondence = Vec::new();
    Correspondence::identity(t.len())
        .write(&mut correspondence)
        .unwrap();
    let tri = t.len();
    let pose_bytes = io::poses::encode(&[p.clone(), p.iter().map(|v| *v * 2.0).collect()]).unwrap();
    let gltf = io::gltf::to_bytes(
        "m.gltf".as_ref(),
        &p,
        &t,
        &[io::gltf::MorphTarget {
            name: "up".into(),
            positions: p.iter().map(|v| *v + Vec3::Y).collect(),
        }],
    )
    .unwrap();
    let (gltf_parts, gltf_bin) = GltfParts::of(&p, &t);
    let gltf_structure_seed = gltf_parts
        .json(&format!(
            "data:application/octet-stream;base64,{}",
            encode_base64(&gltf_bin)
        ))
        .into_bytes();
    let fox = std::fs::read(assets().join("models/Fox.glb")).unwrap();
    let (fox_json, fox_rest) = split_glb(&fox);
    vec![
        (
            "GLB JSON chunk (assets/models/Fox.glb)",
            fox_json,
            bytes(false),
            Box::new(move |b: &[u8]| {
                io::read_mesh_bytes(&pack_glb(b, &fox_rest), "m.glb".as_ref()).is_ok()
            }),
        ),
        (
            "OBJ (assets/meshes/spot.obj)",
            std::fs::read(assets().join("meshes/spot.obj")).unwrap(),
            bytes(false),
            mesh("m.obj"),
        ),
        (
            "OFF",
            off_text(&p, &t).into_bytes(),
            bytes(false),
            mesh("m.off"),
        ),
        ("PLY ASCII", ply(&p, &t, false), bytes(false), mesh("m.ply")),
        ("PLY binary", ply(&p, &t, true), bytes(false), mesh("m.ply")),
        (
            "PLY structure (ASCII)",
            ply(&p, &t, false),
            Box::new(mutate_ply_structure),
            mesh("m.ply"),
        ),
        (
            "PLY structure (binary)",
            ply(&p, &t, true),
            Box::new(mutate_ply_structure),
            mesh("m.ply"),
        ),
        (
            "glTF structure (node trees, buffer lists, accessors)",
            gltf_structure_seed.clone(),
            Box::new(move |_: &[u8], rng: &mut Rng| {
                mutate_gltf_structure(&gltf_parts, &gltf_bin, rng).0
            }),
            Box::new(|b: &[u8]| {
                let name = if b.starts_with(b"glTF") {
                    "m.glb"
                } else {
                    "m.gltf"
                };
                io::read_mesh_bytes(b, name.as_ref()).is_ok()
            }),
        ),
        ("glTF JSON", gltf, bytes(false), mesh("m.gltf")),
        (
            "GLB (assets/models/Fox.glb)",
            std::fs::read(assets().join("models/Fox.glb")).unwrap(),
            bytes(true),
            mesh("m.glb"),
        ),
        (
            "constraints (assets/constraints/spot.txt)",
            std::fs::read(assets().join("constraints/spot.txt")).unwrap(),
            bytes(false),
            Box::new(|b: &[u8]| io::constraints::parse(&String::from_utf8_lossy(b), 829).is_ok()),
        ),
        (
            "markers",
            b"4\n0 1\n2, 3\n4: 5\n# comment\n6 7\n".to_vec(),
            bytes(false),
            Box::new(|b: &[u8]| parse_markers(&String::from_utf8_lossy(b)).is_ok()),
        ),
        (
            "correspondence",
            correspondence,
            bytes(false),
            Box::new(move |b: &[u8]| {
                Correspondence::read(&String::from_utf8_lossy(b))
                    .is_ok_and(|c| c.check(tri, target.triangle_count()).is_ok())
            }),
        ),
        (
            ".poses",
            pose_bytes,
            bytes(false),
            Box::new(|b: &[u8]| io::poses::decode(b).is_ok()),
        ),
        (
            ".transfer",
            b"# recipe\nsource: a.obj\npose: b.obj\npose: c.obj\ntarget: t.obj\nmarkers: m.cons\n"
                .to_vec(),
            bytes(false),
            Box::new(|b: &[u8]| TransferRecipe::parse(&String::from_utf8_lossy(b)).is_ok()),
        ),
        (
            "constraints (bar5000)",
            std::fs::read(fixtures().join("bar5000.txt")).unwrap(),
            bytes(false),
            Box::new(|b: &[u8]| io::constraints::parse(&String::from_utf8_lossy(b), 5204).is_ok()),
        ),
    ]
}

#[test]
fn no_reader_panics_or_hangs_on_mutated_files() {
    let cases: usize = std::env::var("DEFORM_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(400);
    let first_seed: u64 = std::env::var("DEFORM_FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    // a hang is a failure too: the watchdog ends the process if one case runs for a minute
    static DONE: AtomicBool = AtomicBool::new(false);
    let progress = std::sync::Arc::new(std::sync::Mutex::new(Instant::now()));
    let watched = progress.clone();
    std::thread::spawn(move || {
        while !DONE.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(200));
            if watched.lock().map(|t| t.elapsed()).unwrap_or_default() > Duration::from_secs(60) {
                eprintln!("fuzz: a case ran for over a minute (a hang)");
                std::process::exit(2);
            }
        }
    });
    // panics are counted, not printed one by one
    std::panic::set_hook(Box::new(|_| {}));
    let (mut total, mut panics, mut accepted) = (0usize, Vec::new(), 0usize);
    let mut slowest = Duration::ZERO;
    let targets = targets();
    let target_count = targets.len();
    for (name, seed, mutator, read) in targets {
        assert!(read(&seed), "{name}: the unmutated seed must read");
        for case in 0..cases {
            let s = first_seed
                .wrapping_add(case as u64)
                .wrapping_mul(0x9e37_79b9_7f4a_7c15)
                | 1;
            let input = mutator(&seed, &mut Rng(s));
            *progress.lock().unwrap() = Instant::now();
            let start = Instant::now();
            match catch_unwind(AssertUnwindSafe(|| read(&input))) {
                Ok(ok) => accepted += ok as usize,
                Err(_) => panics.push(format!("{name}, seed {s}")),
            }
            slowest = slowest.max(start.elapsed());
            total += 1;
        }
    }
    DONE.store(true, Ordering::Relaxed);
    let _ = std::panic::take_hook();
    eprintln!(
        "fuzz: {total} cases over {target_count} targets, {} panics, 0 hangs, {accepted} accepted as valid, slowest case {:.1} ms",
        panics.len(),
        slowest.as_secs_f64() * 1e3
    );
    assert!(panics.is_empty(), "panics: {panics:?}");
}
