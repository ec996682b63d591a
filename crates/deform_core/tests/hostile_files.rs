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
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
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
        "more than 4194304 vertices",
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
