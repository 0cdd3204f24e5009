//! The folder each command test runs in: fresh and empty under the system's temporary folder,
//! listed before and after a refused command to show it left nothing, removed when dropped.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository's root, where the commands find the committed files.
pub fn repository_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A path as an argument for `xtask`.
pub fn text(path: &Path) -> String {
    path.to_str().expect("UTF-8 path").to_owned()
}

/// A fresh, empty folder for one case, removed when dropped.
pub struct Scratch(PathBuf);

impl Scratch {
    /// The folder of case `case` of the test module `module`.
    pub fn new(module: &str, case: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("xtask-{module}-{}-{case}", std::process::id()));
        if dir.exists() {
            std::fs::remove_dir_all(&dir).unwrap();
        }
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }

    /// The folder itself.
    pub fn folder(&self) -> &Path {
        &self.0
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }

    /// The path of `name` in the folder, as an argument for `xtask`.
    pub fn arg(&self, name: &str) -> String {
        text(&self.path(name))
    }

    /// Writes `contents` as `name` (its folders created); returns its path.
    pub fn write(&self, name: &str, contents: &str) -> PathBuf {
        let path = self.path(name);
        if let Some(folder) = path.parent() {
            std::fs::create_dir_all(folder).unwrap();
        }
        std::fs::write(&path, contents).unwrap();
        path
    }

    /// Every file and folder under the scratch folder, relative to it.
    pub fn listing(&self) -> BTreeSet<PathBuf> {
        fn walk(root: &Path, dir: &Path, out: &mut BTreeSet<PathBuf>) {
            for entry in std::fs::read_dir(dir).unwrap() {
                let path = entry.unwrap().path();
                out.insert(path.strip_prefix(root).unwrap().to_owned());
                if path.is_dir() {
                    walk(root, &path, out);
                }
            }
        }
        let mut out = BTreeSet::new();
        walk(&self.0, &self.0, &mut out);
        out
    }

    /// Runs `xtask` with `args` inside the scratch folder.
    pub fn run(&self, args: &[&str]) -> Output {
        Command::new(env!("CARGO_BIN_EXE_xtask"))
            .args(args)
            .current_dir(&self.0)
            .output()
            .unwrap()
    }
}

impl Scratch {
    /// Runs `xtask` expecting a refusal: non-zero exit without a panic, exactly one stderr
    /// line starting with `error:` and containing every one of `mentions`, nothing on stdout,
    /// and no file added or removed. Returns the error line.
    pub fn expect_failure(&self, args: &[&str], mentions: &[&str]) -> String {
        let before = self.listing();
        let output = self.run(args);
        let stderr = String::from_utf8(output.stderr).unwrap();
        assert!(
            !output.status.success(),
            "{args:?} succeeded; stderr: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
        let lines: Vec<&str> = stderr.lines().collect();
        assert_eq!(
            lines.len(),
            1,
            "{args:?}: stderr is not one line: {stderr:?}"
        );
        assert!(lines[0].starts_with("error: "), "{args:?}: {stderr:?}");
        for mention in mentions {
            assert!(
                lines[0].contains(mention),
                "{args:?}: {mention:?} missing in {stderr:?}"
            );
        }
        assert_eq!(
            String::from_utf8_lossy(&output.stdout),
            "",
            "{args:?} printed before refusing"
        );
        assert_eq!(self.listing(), before, "{args:?} changed the folder");
        lines[0].to_owned()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        // Best effort: a leftover folder under the temporary folder is harmless.
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
