//! Seeded mutation fuzzing of every reader, on stable Rust: each reader gets mutations of a file
//! the repository ships (or one written from a bundled mesh; for GLB also its JSON chunk, repacked), and must return `Ok` or a typed
//! error: never panic, never hang. `DEFORM_FUZZ_CASES` sets the cases per reader (default 400)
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

/// What is fuzzed: a name, the seed bytes, whether mutations keep the length, and the reader.
type Reader = Box<dyn Fn(&[u8]) -> bool>;

fn targets() -> Vec<(&'static str, Vec<u8>, bool, Reader)> {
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
    let fox = std::fs::read(assets().join("models/Fox.glb")).unwrap();
    let (fox_json, fox_rest) = split_glb(&fox);
    vec![
        (
            "GLB JSON chunk (assets/models/Fox.glb)",
            fox_json,
            false,
            Box::new(move |b: &[u8]| {
                io::read_mesh_bytes(&pack_glb(b, &fox_rest), "m.glb".as_ref()).is_ok()
            }),
        ),
        (
            "OBJ (assets/meshes/spot.obj)",
            std::fs::read(assets().join("meshes/spot.obj")).unwrap(),
            false,
            mesh("m.obj"),
        ),
        ("OFF", off_text(&p, &t).into_bytes(), false, mesh("m.off")),
        ("PLY ASCII", ply(&p, &t, false), false, mesh("m.ply")),
        ("PLY binary", ply(&p, &t, true), false, mesh("m.ply")),
        ("glTF JSON", gltf, false, mesh("m.gltf")),
        (
            "GLB (assets/models/Fox.glb)",
            std::fs::read(assets().join("models/Fox.glb")).unwrap(),
            true,
            mesh("m.glb"),
        ),
        (
            "constraints (assets/constraints/spot.txt)",
            std::fs::read(assets().join("constraints/spot.txt")).unwrap(),
            false,
            Box::new(|b: &[u8]| io::constraints::parse(&String::from_utf8_lossy(b), 829).is_ok()),
        ),
        (
            "markers",
            b"4\n0 1\n2, 3\n4: 5\n# comment\n6 7\n".to_vec(),
            false,
            Box::new(|b: &[u8]| parse_markers(&String::from_utf8_lossy(b)).is_ok()),
        ),
        (
            "correspondence",
            correspondence,
            false,
            Box::new(move |b: &[u8]| {
                Correspondence::read(&String::from_utf8_lossy(b))
                    .is_ok_and(|c| c.check(tri, target.triangle_count()).is_ok())
            }),
        ),
        (
            ".poses",
            pose_bytes,
            false,
            Box::new(|b: &[u8]| io::poses::decode(b).is_ok()),
        ),
        (
            ".transfer",
            b"# recipe\nsource: a.obj\npose: b.obj\npose: c.obj\ntarget: t.obj\nmarkers: m.cons\n"
                .to_vec(),
            false,
            Box::new(|b: &[u8]| TransferRecipe::parse(&String::from_utf8_lossy(b)).is_ok()),
        ),
        (
            "constraints (bar5000)",
            std::fs::read(fixtures().join("bar5000.txt")).unwrap(),
            false,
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
    for (name, seed, same_length, read) in targets() {
        assert!(read(&seed), "{name}: the unmutated seed must read");
        for case in 0..cases {
            let s = first_seed
                .wrapping_add(case as u64)
                .wrapping_mul(0x9e37_79b9_7f4a_7c15)
                | 1;
            let input = mutate(&seed, &mut Rng(s), same_length);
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
        "fuzz: {total} cases over 13 targets, {} panics, 0 hangs, {accepted} accepted as valid, slowest case {:.1} ms",
        panics.len(),
        slowest.as_secs_f64() * 1e3
    );
    assert!(panics.is_empty(), "panics: {panics:?}");
}
