//! Crafted files that crashed or aborted earlier readers: each is now a typed error, and no read
//! allocates more than its bytes justify (the largest single allocation is measured by a global
//! allocator and must stay far below 1 GiB).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use deform_core::glam::Vec3;
use deform_core::io::{self, IoError};

/// The system allocator, recording the largest single request.
struct Largest;

static LARGEST: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Largest {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        let _ = TOTAL.try_with(|t| t.set(t.get() + layout.size()));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        let _ = TOTAL.try_with(|t| t.set(t.get() + new_size));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Largest = Largest;

/// Reads `bytes` as a file named `name`, expecting an error that contains `expect`; returns the
/// largest allocation the read made.
fn refused(name: &str, bytes: &[u8], expect: &str) -> usize {
    LARGEST.store(0, Ordering::Relaxed);
    let result = io::read_mesh_bytes(bytes, name.as_ref());
    let largest = LARGEST.load(Ordering::Relaxed);
    match result {
        Err(e) => {
            let text = e.to_string();
            assert!(
                text.contains(expect),
                "{name}: `{text}` should say `{expect}`"
            );
            eprintln!("{name}: {text} (largest allocation {largest} bytes)");
        }
        Ok(d) => panic!("{name}: read {} vertices", d.positions.len()),
    }
    assert!(
        largest < 1 << 30,
        "{name}: allocated {largest} bytes at once"
    );
    largest
}

/// A grid of `k × k` vertices as a self-contained `.gltf` (JSON, embedded buffer).
fn grid_gltf(k: u32) -> String {
    let positions: Vec<Vec3> = (0..k * k)
        .map(|i| Vec3::new((i % k) as f32, (i / k) as f32, 0.0))
        .collect();
    let mut triangles = Vec::new();
    for y in 0..k - 1 {
        for x in 0..k - 1 {
            let v = y * k + x;
            triangles.push([v, v + 1, v + k]);
            triangles.push([v + 1, v + k + 1, v + k]);
        }
    }
    let bytes = io::gltf::to_bytes("grid.gltf".as_ref(), &positions, &triangles, &[]).unwrap();
    String::from_utf8(bytes).unwrap()
}

#[test]
fn crafted_gltf_off_and_ply_files_are_errors_without_large_allocations() {
    // a primitive naming an accessor that does not exist (panicked in the gltf crate's
    // validation)
    let dangling = br#"{"asset":{"version":"2.0"},"meshes":[{"primitives":[{"attributes":{"POSITION":7}}]}],"nodes":[{"mesh":0}],"scenes":[{"nodes":[0]}]}"#;
    refused("dangling.gltf", dangling, "accessor 7");

    // a sparse POSITION accessor of four billion elements with no buffer view (the gltf crate's
    // sparse iterator allocated 48 GB of zeros)
    let sparse = br#"{"asset":{"version":"2.0"},
        "buffers":[{"byteLength":16,"uri":"data:application/octet-stream;base64,AAAAAAAAAAAAAAAAAAAAAA=="}],
        "bufferViews":[{"buffer":0,"byteLength":16}],
        "accessors":[{"count":4000000000,"componentType":5126,"type":"VEC3",
            "sparse":{"count":1,"indices":{"bufferView":0,"componentType":5125},"values":{"bufferView":0}}}],
        "meshes":[{"primitives":[{"attributes":{"POSITION":0}}]}],"nodes":[{"mesh":0}],"scenes":[{"nodes":[0]}]}"#;
    assert!(sparse.len() < 700);
    refused("sparse.gltf", sparse, "more than 4194304 vertices");
    // the same with a count within the bounds: only one element is stored
    let small = String::from_utf8_lossy(sparse).replace("4000000000", "3000");
    refused(
        "sparse_small.gltf",
        small.as_bytes(),
        "stores 1 of its 3000 elements",
    );

    // 19 nodes, each listing the next twice, the last holding a 1,681-vertex grid: 2^18
    // instances of the grid (a 3.2 GB allocation before)
    let grid = grid_gltf(41);
    let chain: Vec<String> = (0..19)
        .map(|i| {
            if i < 18 {
                format!("{{\"children\":[{},{}]}}", i + 1, i + 1)
            } else {
                "{\"mesh\":0}".to_owned()
            }
        })
        .collect();
    let doubled = grid.replace(
        "\"nodes\":[{\"mesh\":0}]",
        &format!("\"nodes\":[{}]", chain.join(",")),
    );
    assert_ne!(doubled, grid);
    refused(
        "doubled.gltf",
        doubled.as_bytes(),
        "instances its meshes again and again",
    );

    // a node that is its own child: bounded by the node-instance cap
    let cycle = grid.replace("\"nodes\":[{\"mesh\":0}]", "\"nodes\":[{\"children\":[0]}]");
    refused("cycle.gltf", cycle.as_bytes(), "node instances");

    // accessors whose ranges leave their buffers (panicked in the gltf crate's reader)
    let outside = grid.replacen("\"byteLength\":", "\"byteLength\":9", 1);
    assert_ne!(outside, grid);
    let largest = refused("outside.gltf", outside.as_bytes(), "buffer");
    assert!(largest < 1 << 20, "{largest}");

    // buffers that name files: refused when read from memory, and never an absolute path
    let external = grid.replacen("data:application/octet-stream;base64,", "/dev/zero#", 1);
    refused("external.gltf", external.as_bytes(), "external file");
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("hostile-files");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("zero.gltf");
    std::fs::write(&path, external.replace("/dev/zero#", "/dev/zero")).unwrap();
    match io::read_mesh_data(&path) {
        Err(IoError::Gltf(e)) => assert!(e.contains("not a relative path"), "{e}"),
        other => panic!("{other:?}"),
    }

    // header counts that claim far more than the file holds (reserved 1.2 GB before)
    let largest = refused(
        "claims.off",
        b"OFF\n99999999 99999999 0\n0 0 0\n",
        "file ends",
    );
    assert!(largest < 1 << 20, "{largest}");
    let ply = b"ply\nformat ascii 1.0\nelement vertex 99999999\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n";
    let largest = refused("claims.ply", ply, "");
    assert!(largest < 1 << 20, "{largest}");
}

#[test]
fn a_grid_and_its_instances_read_as_before() {
    // the checks refuse nothing a well-formed file has: one grid, then two instances of it
    let grid = grid_gltf(5);
    let one = io::read_mesh_bytes(grid.as_bytes(), "g.gltf".as_ref()).unwrap();
    assert_eq!((one.positions.len(), one.triangles.len()), (25, 32));
    let two = grid.replace(
        "\"nodes\":[{\"mesh\":0}]",
        "\"nodes\":[{\"children\":[1,2]},{\"mesh\":0},{\"mesh\":0,\"translation\":[0,0,5]}]",
    );
    let both = io::read_mesh_bytes(two.as_bytes(), "g.gltf".as_ref()).unwrap();
    assert_eq!((both.positions.len(), both.triangles.len()), (50, 64));
    // (children are visited last first, as the reader always has)
    let moved: Vec<Vec3> = one.positions.iter().map(|v| *v + Vec3::Z * 5.0).collect();
    assert_eq!(both.positions[..25], moved[..]);
    assert_eq!(both.positions[25..], one.positions[..]);
}

/// A fresh folder for one test.
fn folder(name: &str) -> std::path::PathBuf {
    let dir =
        std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("hostile-files-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs `f` on another thread and waits at most a minute for it: a hang is a failure, not a
/// test run that never ends.
fn within_a_minute<T: Send + 'static>(what: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (send, receive) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = send.send(f());
    });
    receive
        .recv_timeout(std::time::Duration::from_secs(60))
        .unwrap_or_else(|_| panic!("{what}: still running after a minute (a hang)"))
}

/// `grid` with its embedded buffer moved into the external file `uri` of `dir`, written as
/// `dir/name`; returns the `.gltf` path.
fn with_external_buffer(
    dir: &std::path::Path,
    name: &str,
    uri: &str,
    bin: Option<&str>,
) -> std::path::PathBuf {
    let grid = grid_gltf(5);
    let start = grid.find("data:application/octet-stream;base64,").unwrap();
    let end = start + grid[start..].find('"').unwrap();
    let payload = &grid[start + "data:application/octet-stream;base64,".len()..end];
    let bytes = decode_base64(payload);
    if let Some(bin) = bin {
        std::fs::write(dir.join(bin), &bytes).unwrap();
    }
    let path = dir.join(name);
    std::fs::write(&path, format!("{}{uri}{}", &grid[..start], &grid[end..])).unwrap();
    path
}

fn decode_base64(text: &str) -> Vec<u8> {
    let alphabet = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let (mut out, mut acc, mut bits) = (Vec::new(), 0u32, 0u32);
    for c in text.trim_end_matches('=').bytes() {
        acc = (acc << 6) | alphabet.iter().position(|&a| a == c).unwrap() as u32;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    out
}

// issue 34, item 2
#[test]
fn a_buffer_that_names_a_fifo_is_refused_without_waiting_for_a_writer() {
    let dir = folder("fifo");
    let fifo = dir.join("pipe.bin");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(made.success());
    let path = with_external_buffer(&dir, "fifo.gltf", "pipe.bin", None);
    let result = within_a_minute("a FIFO buffer", move || {
        io::read_mesh_data(&path).map(|_| ())
    });
    match result {
        Err(IoError::Gltf(e)) => assert!(e.contains("not a regular file"), "{e}"),
        other => panic!("{other:?}"),
    }
}

// issue 34, item 3
#[test]
fn a_ply_element_without_properties_and_a_huge_count_is_read_at_once() {
    let ply = b"ply\nformat binary_little_endian 1.0\nelement nothing 18446744073709551615\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n";
    assert!(ply.len() < 220);
    let mut bytes = ply.to_vec();
    for v in [[0f32, 0., 0.], [1., 0., 0.], [0., 1., 0.]] {
        v.iter().for_each(|c| bytes.extend(c.to_le_bytes()));
    }
    bytes.push(3);
    [0i32, 1, 2]
        .iter()
        .for_each(|i| bytes.extend(i.to_le_bytes()));
    let read = within_a_minute("a PLY element of 2^64 - 1 empty records", move || {
        io::read_mesh_bytes(&bytes, "m.ply".as_ref())
            .map(|d| (d.positions.len(), d.triangles.len()))
    });
    assert_eq!(read.unwrap(), (3, 1));
    // with a property, a count the bytes cannot hold is refused before any record is read
    let claims = b"ply\nformat binary_little_endian 1.0\nelement junk 18446744073709551615\nproperty uchar a\nend_header\n\x01";
    let result = within_a_minute("a PLY element of 2^64 - 1 records", move || {
        io::read_mesh_bytes(claims, "m.ply".as_ref()).map(|_| ())
    });
    assert!(result.unwrap_err().to_string().contains("file ends early"));
}

// issue 34, item 4 (the node tree)
#[test]
fn a_node_tree_that_multiplies_a_mesh_is_refused_though_within_the_vertex_cap() {
    // a 1,024-vertex grid instanced 4,000 times (one node listing the grid's node 4,000 times):
    // 4,096,000 vertices from 70 KB of file, under MAX_VERTICES
    let grid = grid_gltf(32);
    let nodes = format!(
        "\"nodes\":[{{\"children\":[{}]}},{{\"mesh\":0}}]",
        vec!["1"; 4000].join(",")
    );
    let many = grid.replace("\"nodes\":[{\"mesh\":0}]", &nodes);
    assert_ne!(many, grid);
    assert!(many.len() < 100_000, "{}", many.len());
    const { assert!(4000 * 1024 < io::gltf::MAX_VERTICES) };
    refused(
        "many.gltf",
        many.as_bytes(),
        "instances its meshes again and again",
    );
}

// third round: distinct accessors over the same bytes (4,000 POSITION accessors on one buffer
// view, one primitive each) read the grid's vertices 4,000 times, past the per-accessor count
#[test]
fn distinct_accessors_over_the_same_bytes_are_refused_as_instancing() {
    let grid = grid_gltf(32);
    let position = grid
        .split("\"POSITION\":")
        .nth(1)
        .and_then(|rest| rest.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|n| n.parse::<usize>().ok())
        .expect("a POSITION accessor");
    let accessors_at = grid.find("\"accessors\":[").expect("accessors") + "\"accessors\":[".len();
    // the accessors' objects, split at their top-level commas
    let (mut depth, mut objects, mut start) = (0, Vec::new(), accessors_at);
    for (i, c) in grid[accessors_at..].char_indices() {
        let i = accessors_at + i;
        match c {
            '{' | '[' => depth += 1,
            '}' if depth == 1 => {
                objects.push(&grid[start..=i]);
                depth -= 1;
            }
            '}' => depth -= 1,
            ']' if depth == 0 => break,
            ']' => depth -= 1,
            ',' if depth == 0 => start = i + 1,
            _ => {}
        }
    }
    let count = objects.len();
    let copy = objects[position];
    let extra = vec![copy; 4000].join(",");
    let primitive = grid
        .split("\"primitives\":[")
        .nth(1)
        .and_then(|rest| rest.split("]}").next())
        .expect("a primitive");
    let primitives: Vec<String> = (0..4000)
        .map(|k| {
            primitive.replacen(
                &format!("\"POSITION\":{position}"),
                &format!("\"POSITION\":{}", count + k),
                1,
            )
        })
        .collect();
    let many = grid
        .replacen(
            &format!("{}]", objects[count - 1]),
            &format!("{},{extra}]", objects[count - 1]),
            1,
        )
        .replacen(primitive, &primitives.join(","), 1);
    assert!(many.len() > grid.len() + 4000 * copy.len());
    // each primitive alone is a fine mesh
    assert!(io::read_mesh_bytes(grid.as_bytes(), "grid.gltf".as_ref()).is_ok());
    refused("accessors.gltf", many.as_bytes(), "from the same bytes");
}

thread_local! {
    /// Bytes this thread allocated in all since the last reset (by the same allocator as
    /// [`LARGEST`]).
    static TOTAL: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

// issue 34, item 4 (the buffer list)
#[test]
fn a_file_that_many_buffers_name_is_read_once() {
    let dir = folder("buffer-list");
    let path = with_external_buffer(&dir, "list.gltf", "grid.bin", Some("grid.bin"));
    // the grid's buffer padded to 600 KB, and listed 1,000 times
    let bin = dir.join("grid.bin");
    let mut bytes = std::fs::read(&bin).unwrap();
    let used = bytes.len();
    bytes.resize(600_000, 0);
    std::fs::write(&bin, &bytes).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let one = format!("{{\"byteLength\":{used},\"uri\":\"grid.bin\"}}");
    assert!(text.contains(&one), "{text}");
    let many = vec![format!("{{\"byteLength\":600000,\"uri\":\"grid.bin\"}}"); 1000].join(",");
    std::fs::write(&path, text.replace(&one, &many)).unwrap();
    TOTAL.with(|t| t.set(0));
    let d = io::read_mesh_data(&path).unwrap();
    let total = TOTAL.with(|t| t.get());
    assert_eq!(d.positions.len(), 25);
    assert!(
        total < 50 << 20,
        "allocated {total} bytes for a 600 KB file"
    );
}

// issue 34, item 6
#[test]
fn a_buffer_uri_that_is_a_link_out_of_the_folder_is_refused() {
    let dir = folder("link");
    let inside = dir.join("inside");
    std::fs::create_dir_all(&inside).unwrap();
    let path = with_external_buffer(&inside, "link.gltf", "grid.bin", Some("../outside.bin"));
    std::os::unix::fs::symlink(dir.join("outside.bin"), inside.join("grid.bin")).unwrap();
    match io::read_mesh_data(&path) {
        Err(IoError::Gltf(e)) => assert!(e.contains("leaves the file's folder"), "{e}"),
        other => panic!("{other:?}"),
    }
    // a link that stays inside is followed
    std::fs::rename(dir.join("outside.bin"), inside.join("real.bin")).unwrap();
    std::fs::remove_file(inside.join("grid.bin")).unwrap();
    std::os::unix::fs::symlink("real.bin", inside.join("grid.bin")).unwrap();
    assert_eq!(io::read_mesh_data(&path).unwrap().positions.len(), 25);
}

// issue 34, item 13
#[test]
fn a_byte_order_mark_does_not_hide_the_first_vertex() {
    let obj = "\u{feff}v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";
    let d = io::read_mesh_bytes(obj.as_bytes(), "m.obj".as_ref()).unwrap();
    assert_eq!(d.positions, vec![Vec3::ZERO, Vec3::X, Vec3::Y]);
    let off = "\u{feff}OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
    let d = io::read_mesh_bytes(off.as_bytes(), "m.off".as_ref()).unwrap();
    assert_eq!(d.positions.len(), 3);
}

// a byte-order mark before the first line of the other text formats a user edits by hand
#[test]
fn a_byte_order_mark_does_not_hide_the_first_line_of_constraints_selections_transforms_or_markers()
{
    let constraints = io::constraints::parse("\u{feff}0 1 2 3\n1 0 0 0\n", 3).unwrap();
    assert_eq!(constraints.len(), 2);
    assert_eq!(constraints[0], (0, Vec3::new(1.0, 2.0, 3.0)));
    let selection = io::survey::parse_selection("\u{feff}1\n0 2\n", 3).unwrap();
    assert_eq!(selection.len(), 3);
    let identity = "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n";
    let transform = io::survey::parse_transform(&format!("\u{feff}{identity}")).unwrap();
    assert_eq!(transform, deform_core::glam::DMat4::IDENTITY);
    let markers = deform_core::correspondence::parse_markers("\u{feff}2\n0 1\n2 3\n").unwrap();
    assert_eq!(markers, vec![[0, 1], [2, 3]]);
}

// third round: what is wrong with a file as a whole names no line ("line 0"), and a binary
// body's capacity is counted without the separator an ASCII one would need
#[test]
fn whole_file_errors_name_no_line_and_count_a_binary_body_right() {
    let mut ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\n\
property float y\nproperty float z\nelement junk 100\nproperty uchar a\nend_header\n"
        .to_vec();
    ply.extend([7u8; 74]);
    let text = io::read_mesh_bytes(&ply, "short.ply".as_ref())
        .unwrap_err()
        .to_string();
    assert!(text.contains("hold at most 74;"), "{text}");
    assert!(!text.contains("line 0"), "{text}");
    let seventeen = vec!["1"; 17].join(" ");
    let text = io::survey::parse_transform(&seventeen)
        .unwrap_err()
        .to_string();
    assert!(!text.contains("line 0"), "{text}");
}

// issue 34, item 17 (a long URI)
#[test]
fn a_buffer_uri_longer_than_its_display_is_opened_by_its_full_name() {
    let dir = folder("long-uri");
    let name = format!("{}.bin", "b".repeat(120));
    let path = with_external_buffer(&dir, "long.gltf", &name, Some(&name));
    assert_eq!(io::read_mesh_data(&path).unwrap().positions.len(), 25);
}

// issue 34, item 18 (a pair out of range)
#[test]
fn a_correspondence_pair_out_of_range_is_named_as_such() {
    let c = deform_core::correspondence::Correspondence {
        source_triangles: 800,
        target_triangles: 1654,
        pairs: vec![[0, 0], [900, 3]],
        made_from: None,
    };
    let e = c.check(800, 1654).unwrap_err().to_string();
    assert!(!e.contains("the meshes have 800 and 1654"), "{e}");
    assert!(e.contains("900"), "{e}");
}
