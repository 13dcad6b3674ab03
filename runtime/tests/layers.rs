//! The runtime's modules depend on each other one way: no file imports a module that imports
//! it back, and the folders keep their layers (`cli` on top; `control` and `learn` beside
//! each other; `ipc`, `tasks`, `log`, `rt` below). This reads every `crate::`, `super::` and
//! child-module path in `runtime/src` (test modules excluded) and resolves it to the file of
//! the module it names.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Module path (e.g. `["control", "tick"]`) of every source file.
fn modules(src: &Path) -> BTreeMap<Vec<String>, PathBuf> {
    let mut out = BTreeMap::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let rel = path.strip_prefix(src).unwrap();
            let mut parts: Vec<String> = rel
                .iter()
                .map(|p| p.to_string_lossy().trim_end_matches(".rs").to_string())
                .collect();
            if parts.last().is_some_and(|p| p == "mod" || p == "lib") {
                parts.pop();
            }
            if parts == ["main"] {
                continue; // the binary is its own crate
            }
            out.insert(parts, path);
        }
    }
    out
}

/// The paths a use tree names: `a::{b, c::d}` gives `a::b` and `a::c::d`.
fn expand(tree: &str) -> Vec<Vec<String>> {
    let tree = tree.trim();
    let Some(open) = tree.find('{') else {
        return vec![
            tree.split("::")
                .map(|s| s.trim().to_string())
                .filter(|s| !s.is_empty())
                .collect(),
        ];
    };
    let prefix: Vec<String> = tree[..open]
        .split("::")
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect();
    let inner = &tree[open + 1..tree.rfind('}').unwrap_or(tree.len())];
    let (mut items, mut depth, mut start) = (Vec::new(), 0, 0);
    for (i, ch) in inner.char_indices() {
        match ch {
            '{' => depth += 1,
            '}' => depth -= 1,
            ',' if depth == 0 => {
                items.push(&inner[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    items.push(&inner[start..]);
    items
        .into_iter()
        .filter(|s| !s.trim().is_empty())
        .flat_map(|item| {
            expand(item).into_iter().map(|tail| {
                let mut p = prefix.clone();
                p.extend(tail);
                p
            })
        })
        .collect()
}

/// The longest prefix of `path` that is a module.
fn resolve(path: &[String], modules: &BTreeMap<Vec<String>, PathBuf>) -> Option<Vec<String>> {
    (1..=path.len())
        .rev()
        .map(|n| path[..n].to_vec())
        .find(|p| modules.contains_key(p))
}

/// The path expressions in `code` that start with one of `starts` (`crate::`, `super::`,
/// `child::`), each with the rest of its use tree.
fn paths_after<'a>(code: &'a str, start: &str) -> Vec<&'a str> {
    let mut out = Vec::new();
    let mut from = 0;
    while let Some(i) = code[from..].find(start) {
        let at = from + i;
        let before = code[..at].chars().last();
        from = at + start.len();
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
            continue;
        }
        let rest = &code[from..];
        // Identifiers and `::`, then at most one balanced `{...}` group.
        let mut end = rest.len();
        let mut depth = 0;
        for (i, c) in rest.char_indices() {
            match c {
                '{' => depth += 1,
                '}' => {
                    depth -= 1;
                    if depth == 0 {
                        end = i + 1;
                        break;
                    }
                }
                c if depth > 0 || c.is_alphanumeric() || c == '_' || c == ':' => {}
                _ => {
                    end = i;
                    break;
                }
            }
        }
        out.push(&rest[..end]);
    }
    out
}

/// The modules each module's file refers to (itself excluded).
fn graph(src: &Path) -> BTreeMap<Vec<String>, BTreeSet<Vec<String>>> {
    let modules = modules(src);
    let mut edges = BTreeMap::new();
    for (module, file) in &modules {
        let text = std::fs::read_to_string(file).unwrap();
        // Test modules may reach anywhere; comments are not imports.
        let code: String = text
            .split("#[cfg(test)]")
            .next()
            .unwrap()
            .lines()
            .filter(|l| !l.trim_start().starts_with("//"))
            .collect::<Vec<_>>()
            .join("\n");
        let is_folder = file.ends_with("mod.rs") || file.ends_with("lib.rs");
        let parent: Vec<String> = if is_folder {
            module.clone()
        } else {
            module[..module.len().saturating_sub(1)].to_vec()
        };
        let mut out = BTreeSet::new();
        let mut add = |base: &[String], tail: &str| {
            for p in expand(tail) {
                let mut full = base.to_vec();
                full.extend(p);
                if let Some(m) = resolve(&full, &modules)
                    && &m != module
                {
                    out.insert(m);
                }
            }
        };
        for tail in paths_after(&code, "crate::") {
            add(&[], tail);
        }
        let up = if is_folder {
            module[..module.len().saturating_sub(1)].to_vec()
        } else {
            parent[..parent.len().saturating_sub(1)].to_vec()
        };
        for tail in paths_after(&code, "super::") {
            add(&up, tail);
        }
        // Paths to child modules of a folder (`tick::Loop`, `pub use writer::...`).
        if is_folder {
            for child in modules
                .keys()
                .filter(|k| k.len() == module.len() + 1 && k.starts_with(module))
            {
                let name = child.last().unwrap();
                if !paths_after(&code, &format!("{name}::")).is_empty() {
                    out.insert(child.clone());
                }
            }
        }
        edges.insert(module.clone(), out);
    }
    edges
}

/// The tree checked: `runtime/src`, or `ADVICE_LAYERS_SRC` (to check another checkout).
fn src() -> PathBuf {
    std::env::var_os("ADVICE_LAYERS_SRC")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("CARGO_MANIFEST_DIR").map(|d| PathBuf::from(d).join("src")))
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("src"))
}

fn name(m: &[String]) -> String {
    if m.is_empty() {
        "lib".into()
    } else {
        m.join("::")
    }
}

/// A cycle in `edges`, if there is one, as the modules along it.
fn find_cycle<N: Ord + Clone>(edges: &BTreeMap<N, BTreeSet<N>>) -> Option<Vec<N>> {
    fn visit<N: Ord + Clone>(
        n: &N,
        edges: &BTreeMap<N, BTreeSet<N>>,
        state: &mut BTreeMap<N, u8>,
        path: &mut Vec<N>,
    ) -> Option<Vec<N>> {
        match state.get(n) {
            Some(2) => return None,
            Some(1) => {
                let at = path.iter().position(|p| p == n).unwrap();
                let mut cycle = path[at..].to_vec();
                cycle.push(n.clone());
                return Some(cycle);
            }
            _ => {}
        }
        state.insert(n.clone(), 1);
        path.push(n.clone());
        for m in edges.get(n).into_iter().flatten() {
            if let Some(c) = visit(m, edges, state, path) {
                return Some(c);
            }
        }
        path.pop();
        state.insert(n.clone(), 2);
        None
    }
    let mut state = BTreeMap::new();
    edges
        .keys()
        .find_map(|n| visit(n, edges, &mut state, &mut Vec::new()))
}

#[test]
fn no_file_imports_a_module_that_imports_it_back() {
    let edges = graph(&src());
    assert!(edges.len() > 20, "the source tree was found: {edges:?}");
    if let Some(cycle) = find_cycle(&edges) {
        let names: Vec<String> = cycle.iter().map(|m| name(m)).collect();
        panic!("import cycle: {}", names.join(" -> "));
    }
}

#[test]
fn folders_keep_their_layers() {
    // Each top-level module's layer; a module may depend on its own layer's lower-listed
    // neighbours' layers only downwards.
    let layer = |top: &str| match top {
        "cli" => 3,
        "control" | "learn" | "bridge" => 2,
        "log" => 1,
        "ipc" | "tasks" | "rt" | "proto" => 0,
        other => {
            panic!("a top-level module with no layer: {other} (add it here and in ARCHITECTURE.md)")
        }
    };
    let mut folders: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (from, tos) in graph(&src()) {
        let Some(a) = from.first() else { continue };
        for to in tos {
            let Some(b) = to.first() else { continue };
            if a != b {
                assert!(
                    layer(a) > layer(b) || (layer(a) == 0 && layer(b) == 0),
                    "{} uses {}: `{a}` may not depend on `{b}`",
                    name(&from),
                    name(&to)
                );
                folders.entry(a.clone()).or_default().insert(b.clone());
            }
        }
    }
    assert!(
        find_cycle(&folders).is_none(),
        "folders in a cycle: {folders:?}"
    );
    // The processes never see the whole config.
    for process in ["control", "learn", "bridge", "tasks", "log", "rt", "ipc"] {
        assert!(
            !folders.get(process).is_some_and(|d| d.contains("cli")),
            "{process} depends on cli"
        );
    }
}

#[test]
fn the_checker_sees_a_cycle_when_there_is_one() {
    let m = |s: &str| s.to_string();
    let edges = BTreeMap::from([
        (m("a"), BTreeSet::from([m("b")])),
        (m("b"), BTreeSet::from([m("c")])),
        (m("c"), BTreeSet::from([m("a")])),
    ]);
    assert_eq!(
        find_cycle(&edges),
        Some(vec![m("a"), m("b"), m("c"), m("a")])
    );
    assert_eq!(
        expand("x::{y, z::{p, q}}"),
        vec![
            vec![m("x"), m("y")],
            vec![m("x"), m("z"), m("p")],
            vec![m("x"), m("z"), m("q")]
        ]
    );
    let code =
        "use crate::control::{ClockKind, schedule::Next};\nlet a = crate::tasks::Task::new(c);";
    assert_eq!(
        paths_after(code, "crate::"),
        vec!["control::{ClockKind, schedule::Next}", "tasks::Task::new"]
    );
}
