//! Repository rules checked as tests: every Rust file opens with a `//!` line, no `dbg!` is
//! left in, and the leaf crates depend on no other workspace crate but `tracking-core`.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).to_path_buf()
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name();
        if name == "target" || name.to_string_lossy().starts_with('.') {
            continue;
        }
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

#[test]
fn every_rust_file_opens_with_a_module_doc_line() {
    let mut files = Vec::new();
    rust_files(&root().join("crates"), &mut files);
    rust_files(&root().join("xtask"), &mut files);
    assert!(files.len() > 40, "found only {} files", files.len());
    let missing: Vec<String> = files
        .iter()
        .filter(|path| {
            std::fs::read_to_string(path)
                .map(|text| !text.starts_with("//!"))
                .unwrap_or(true)
        })
        .map(|path| path.display().to_string())
        .collect();
    assert!(
        missing.is_empty(),
        "files without a leading //! line: {missing:?}"
    );
}

#[test]
fn no_dbg_macro_is_left_in() {
    let mut files = Vec::new();
    rust_files(&root().join("crates"), &mut files);
    rust_files(&root().join("xtask"), &mut files);
    let needle = concat!("dbg", "!(");
    let offending: Vec<String> = files
        .iter()
        .filter(|path| std::fs::read_to_string(path).is_ok_and(|text| text.contains(needle)))
        .map(|path| path.display().to_string())
        .collect();
    assert!(offending.is_empty(), "dbg! in {offending:?}");
}

#[test]
fn leaf_crates_depend_only_on_tracking_core() {
    let workspace_crates = [
        "koopman-edmd",
        "rbf-observer",
        "mpc-qp",
        "event-trigger",
        "vehicle-sim",
        "tracking",
        "recording",
    ];
    for leaf in [
        "koopman-edmd",
        "rbf-observer",
        "mpc-qp",
        "event-trigger",
        "vehicle-sim",
        "recording",
    ] {
        let manifest = std::fs::read_to_string(root().join("crates").join(leaf).join("Cargo.toml"))
            .expect("leaf manifest");
        let dependencies = manifest
            .split("\n[")
            .filter(|section| {
                section.starts_with("dependencies") || section.starts_with("dev-dependencies")
            })
            .collect::<Vec<_>>()
            .join("\n");
        for other in workspace_crates {
            let depends = dependencies.lines().any(|line| {
                line.trim_start().starts_with(&format!("{other}."))
                    || line.trim_start().starts_with(&format!("{other} "))
            });
            assert!(!depends, "{leaf} depends on {other}");
        }
    }
}
