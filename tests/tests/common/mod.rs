//! Helpers shared by the end-to-end tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `advice` binary built beside this test (`cargo test --workspace` builds it), or
/// `$ADVICE_BIN`.
pub fn binary() -> PathBuf {
    if let Some(bin) = std::env::var_os("ADVICE_BIN") {
        return bin.into();
    }
    let exe = std::env::current_exe().unwrap();
    let bin = exe.parent().and_then(Path::parent).unwrap().join("advice");
    assert!(
        bin.exists(),
        "{} is missing: run `cargo test --workspace` (or set ADVICE_BIN)",
        bin.display()
    );
    bin
}

/// Runs `advice args...` to completion.
pub fn advice(args: &[&str]) -> Output {
    Command::new(binary())
        .args(args)
        .output()
        .expect("run advice")
}

/// The workspace root.
pub fn workspace() -> PathBuf {
    // Cargo sets CARGO_MANIFEST_DIR for the test process too; prefer it to the compile-time
    // value, which is stale when a target directory is shared between two checkouts.
    std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// The Python with pinocchio and mcap (`.ci/test` sets `ADVICE_PYTHON`).
pub fn python() -> PathBuf {
    std::env::var_os("ADVICE_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace().join(".venv/bin/python"))
}

/// A fresh path in this test process's temporary folder.
pub fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("advice-e2e-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Stdout and stderr of a finished command.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The `summary: {...}` line `advice control` prints at the end.
pub fn summary(stdout: &str) -> serde_json::Value {
    let line = stdout
        .lines()
        .find_map(|l| l.strip_prefix("summary: "))
        .unwrap_or_else(|| panic!("no summary in\n{stdout}"));
    serde_json::from_str(line).unwrap()
}
