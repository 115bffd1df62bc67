//! The library's layers (the module list of `src/lib.rs`, in order) import only downward: no
//! `crate::` path in a module's code names a module listed after it. The binary's own modules
//! (`src/cli/`) sit above them all.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The layers in the order `src/lib.rs` documents them (its `//! - [`name`]` lines).
fn layers(lib: &str) -> Vec<String> {
    lib.lines()
        .filter_map(|l| l.strip_prefix("//! - [`"))
        .filter_map(|l| l.split_once('`').map(|(name, _)| name.to_string()))
        .collect()
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("src is readable") {
        let path = entry.expect("a directory entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The first-level modules a source text names through `crate::name` outside comments.
fn crate_paths(text: &str) -> BTreeSet<String> {
    let mut names = BTreeSet::new();
    for line in text.lines() {
        let code = line.split("//").next().unwrap_or("");
        let mut rest = code;
        while let Some(at) = rest.find("crate::") {
            let after = &rest[at + "crate::".len()..];
            let name: String = after
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            // Not a path that merely ends in `crate` (`servo_crate::x`).
            let before = rest[..at].chars().next_back();
            if !name.is_empty() && !before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_') {
                names.insert(name);
            }
            rest = after;
        }
    }
    names
}

/// Every `crate::` edge of the library's files in `src/` as `(from, to, file)` (the binary's
/// modules, `mod` lines of `src/main.rs`, use the library by name, `servo::`).
fn edges(src: &Path, layers: &[String]) -> Vec<(usize, usize, String)> {
    let main = std::fs::read_to_string(src.join("main.rs")).unwrap();
    let binary: Vec<String> = main
        .lines()
        .filter_map(|l| l.strip_prefix("mod "))
        .map(|l| l.trim_end_matches(';').to_string())
        .collect();
    let mut files = Vec::new();
    rust_files(src, &mut files);
    files.sort();
    let mut found = Vec::new();
    for file in files {
        let relative = file.strip_prefix(src).unwrap();
        let top = relative
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_string();
        if top == "lib" || top == "main" || binary.contains(&top) {
            continue;
        }
        let from = layers
            .iter()
            .position(|l| *l == top)
            .unwrap_or_else(|| panic!("src/{} is in no layer of src/lib.rs", relative.display()));
        let text = std::fs::read_to_string(&file).unwrap();
        for name in crate_paths(&text) {
            if let Some(to) = layers.iter().position(|l| *l == name) {
                found.push((from, to, relative.display().to_string()));
            }
        }
    }
    found
}

#[test]
fn every_module_of_the_library_is_a_listed_layer_and_imports_only_downward() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let lib = std::fs::read_to_string(root.join("src/lib.rs")).unwrap();
    let layers = layers(&lib);
    let declared: BTreeSet<String> = lib
        .lines()
        .filter_map(|l| l.strip_prefix("pub mod "))
        .map(|l| l.trim_end_matches(';').to_string())
        .collect();
    assert_eq!(
        layers.iter().cloned().collect::<BTreeSet<_>>(),
        declared,
        "the layer list of src/lib.rs names every module once"
    );
    assert_eq!(layers.len(), declared.len(), "no layer listed twice");
    let edges = edges(&root.join("src"), &layers);
    // The checker sees the edges: the loop uses the laws, the laws the vision pipeline.
    assert!(edges
        .iter()
        .any(|(f, t, _)| layers[*f] == "sim" && layers[*t] == "control"));
    assert!(edges
        .iter()
        .any(|(f, t, _)| layers[*f] == "control" && layers[*t] == "vision"));
    let back: Vec<String> = edges
        .iter()
        .filter(|(from, to, _)| to > from)
        .map(|(from, to, file)| format!("{} -> {} (src/{file})", layers[*from], layers[*to]))
        .collect();
    assert!(
        back.is_empty(),
        "imports that run back up the layers of src/lib.rs:\n{}",
        back.join("\n")
    );
}

#[test]
fn the_checker_finds_a_back_edge_and_ignores_comments() {
    let expected: Vec<String> = ["geometry", "scene"].map(String::from).to_vec();
    let code = "use crate::scene::Scene; // crate::geometry\n/// [`crate::geometry`]\n";
    let names = crate_paths(code);
    assert_eq!(names, BTreeSet::from(["scene".to_string()]));
    assert!(crate_paths("let x = servo_crate::geometry::y;").is_empty());
    assert_eq!(
        layers("//! - [`geometry`]: a\n//! - [`scene`]: b\n"),
        expected
    );
}
