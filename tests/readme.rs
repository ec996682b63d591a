//! The README's quick start is `examples/minimal.rs` word for word, so the snippet a user pastes
//! is the example CI builds and runs.

#[test]
fn the_readme_quick_start_is_the_minimal_example() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let example = std::fs::read_to_string(root.join("examples/minimal.rs")).unwrap();
    let section = readme
        .split("## Quick start")
        .nth(1)
        .expect("the README has a quick start");
    let code = section
        .split("```rust\n")
        .nth(1)
        .and_then(|s| s.split("```").next())
        .expect("the quick start has a Rust block");
    assert_eq!(
        code, example,
        "README.md's quick start differs from examples/minimal.rs"
    );
}
