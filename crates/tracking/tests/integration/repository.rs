//! Repository rules checked as tests: every Rust file opens with a `//!` line, no `dbg!` is
//! left in, the leaf crates depend on no other workspace crate but `tracking-core` (manifests
//! parsed with `toml`), the controller side never on the simulator, and no `xtask` command
//! module imports another.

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

/// The workspace crates under `crates/`: package name -> parsed manifest.
fn workspace_manifests() -> std::collections::BTreeMap<String, toml::Table> {
    let mut manifests = std::collections::BTreeMap::new();
    for entry in std::fs::read_dir(root().join("crates")).expect("crates folder") {
        let path = entry.expect("entry").path().join("Cargo.toml");
        let Ok(text) = std::fs::read_to_string(&path) else {
            continue;
        };
        let manifest: toml::Table = text
            .parse()
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let name = manifest["package"]["name"]
            .as_str()
            .expect("package name")
            .to_owned();
        manifests.insert(name, manifest);
    }
    manifests
}

/// The names of every dependency of a manifest: normal, dev and build, plain and per target.
fn dependency_names(manifest: &toml::Table) -> Vec<String> {
    let sections = ["dependencies", "dev-dependencies", "build-dependencies"];
    let mut tables: Vec<&toml::Table> = sections
        .iter()
        .filter_map(|section| manifest.get(*section).and_then(toml::Value::as_table))
        .collect();
    if let Some(targets) = manifest.get("target").and_then(toml::Value::as_table) {
        for target in targets.values().filter_map(toml::Value::as_table) {
            tables.extend(
                sections
                    .iter()
                    .filter_map(|section| target.get(*section).and_then(toml::Value::as_table)),
            );
        }
    }
    tables
        .iter()
        .flat_map(|table| {
            table.iter().map(|(key, value)| {
                // `alias = { package = "real-name", ... }` depends on `real-name`.
                value
                    .get("package")
                    .and_then(toml::Value::as_str)
                    .unwrap_or(key)
                    .to_owned()
            })
        })
        .collect()
}

/// The workspace crates `name` depends on.
fn workspace_dependencies(
    manifests: &std::collections::BTreeMap<String, toml::Table>,
    name: &str,
) -> Vec<String> {
    dependency_names(&manifests[name])
        .into_iter()
        .filter(|dependency| manifests.contains_key(dependency))
        .collect()
}

#[test]
fn leaf_crates_depend_only_on_tracking_core() {
    let manifests = workspace_manifests();
    for named in [
        "koopman-edmd",
        "rbf-observer",
        "mpc-qp",
        "event-trigger",
        "vehicle-sim",
        "tracking-core",
        "tracking",
        "experiments",
    ] {
        assert!(
            manifests.contains_key(named),
            "no crate {named} under crates/"
        );
    }
    // Every crate but the facade, the experiments and the core is a leaf, new ones included.
    let leaves = manifests
        .keys()
        .filter(|name| !["tracking", "experiments", "tracking-core"].contains(&name.as_str()));
    for leaf in leaves {
        let others: Vec<String> = workspace_dependencies(&manifests, leaf)
            .into_iter()
            .filter(|dependency| dependency != "tracking-core")
            .collect();
        assert!(others.is_empty(), "{leaf} depends on {others:?}");
    }
}

#[test]
fn controller_crates_never_depend_on_the_simulator() {
    let manifests = workspace_manifests();
    for controller_side in ["koopman-edmd", "rbf-observer", "mpc-qp", "event-trigger"] {
        let dependencies = workspace_dependencies(&manifests, controller_side);
        assert!(
            !dependencies.iter().any(|d| d == "vehicle-sim"),
            "{controller_side} depends on vehicle-sim"
        );
    }
}

#[test]
fn experiments_depend_on_the_facade_only() {
    let manifests = workspace_manifests();
    assert_eq!(
        workspace_dependencies(&manifests, "experiments"),
        ["tracking"]
    );
}

/// The command modules of `xtask`: those `main.rs` dispatches to (`=> name::run(`).
fn xtask_command_modules(main: &str) -> Vec<String> {
    main.lines()
        .filter_map(|line| {
            let (_, after) = line.split_once("=> ")?;
            let (module, _) = after.split_once("::run(")?;
            Some(module.trim().to_owned())
        })
        .collect()
}

/// The modules of `crate` a source file names (`use crate::x`, `crate::x::...`).
fn crate_modules_named(source: &str) -> Vec<String> {
    source
        .match_indices("crate::")
        .filter_map(|(at, _)| {
            let rest = &source[at + "crate::".len()..];
            let end = rest
                .find(|c: char| !(c.is_alphanumeric() || c == '_'))
                .unwrap_or(rest.len());
            (end > 0).then(|| rest[..end].to_owned())
        })
        .collect()
}

#[test]
fn no_xtask_command_imports_another() {
    let src = root().join("xtask/src");
    let main = std::fs::read_to_string(src.join("main.rs")).expect("xtask main.rs");
    let commands = xtask_command_modules(&main);
    assert!(commands.len() >= 8, "found commands {commands:?}");
    for command in &commands {
        let path = src.join(format!("{command}.rs"));
        let source =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let imported: Vec<String> = crate_modules_named(&source)
            .into_iter()
            .filter(|module| module != command && commands.contains(module))
            .collect();
        assert!(imported.is_empty(), "xtask {command} imports {imported:?}");
    }
}

#[test]
fn the_import_scan_sees_a_command_import() {
    let commands = xtask_command_modules(
        "    Command::A(args) => train::run(args),\n    Command::B(args) => track::run(args),",
    );
    assert_eq!(commands, ["train", "track"]);
    let named = crate_modules_named("use crate::train::load_model;\nlet x = crate::cli::root();");
    assert_eq!(named, ["train", "cli"]);
}
