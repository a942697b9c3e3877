//! The library's top-level modules import one another without a cycle.
//!
//! The graph is read from the sources: an edge X → Y for every `crate::Y`
//! (or `crate::{…, Y, …}`) in the files of module X (`src/X.rs` and
//! everything under `src/X/`), outside comments and unit-test modules.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

type Graph = BTreeMap<String, BTreeSet<String>>;

/// The `.rs` files under `dir`, recursively.
fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The top-level modules of the library and their files; the binary
/// (`main.rs`, `bin/`) and the crate root are not modules.
fn modules(src: &Path) -> BTreeMap<String, Vec<PathBuf>> {
    let mut mods: BTreeMap<String, Vec<PathBuf>> = BTreeMap::new();
    for e in std::fs::read_dir(src).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_stem().unwrap().to_string_lossy().into_owned();
        if name == "bin" || name == "main" || name == "lib" {
            continue;
        }
        if p.is_dir() {
            rust_files(&p, mods.entry(name).or_default());
        } else if p.extension().is_some_and(|x| x == "rs") {
            mods.entry(name).or_default().push(p);
        }
    }
    mods
}

/// `text` without comments and without its unit-test module (`#[cfg(test)]
/// mod tests`, which may use test helpers of any module).
fn code_of(text: &str) -> String {
    let text = match text.find("#[cfg(test)]\nmod tests {") {
        Some(i) => &text[..i],
        None => text,
    };
    text.lines().map(|l| l.find("//").map_or(l, |i| &l[..i])).collect::<Vec<_>>().join("\n")
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// The modules named right after `crate::` in `code`: `crate::a::…` and
/// each top-level name of `crate::{a, b::c, …}`.
fn crate_paths(code: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        let before = rest[..i].chars().next_back();
        rest = &rest[i + "crate::".len()..];
        if before.is_some_and(is_ident) {
            continue; // `medzone_crate::`, not a path of this crate
        }
        if let Some(group) = rest.strip_prefix('{') {
            let (mut depth, mut name, mut at_top) = (0, String::new(), true);
            for c in group.chars() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        if !name.is_empty() {
                            out.insert(std::mem::take(&mut name));
                        }
                        at_top = true;
                    }
                    c if is_ident(c) && at_top && depth == 0 => name.push(c),
                    _ => {
                        if !name.is_empty() {
                            out.insert(std::mem::take(&mut name));
                        }
                        if !c.is_whitespace() {
                            at_top = false;
                        }
                    }
                }
            }
            if !name.is_empty() {
                out.insert(name);
            }
        } else {
            out.insert(rest.chars().take_while(|&c| is_ident(c)).collect());
        }
    }
    out
}

fn graph(src: &Path) -> Graph {
    let mods = modules(src);
    let mut g = Graph::new();
    for (m, files) in &mods {
        let deps = g.entry(m.clone()).or_default();
        for f in files {
            if f.file_name().is_some_and(|n| n == "tests.rs") {
                continue; // a module's unit tests in a file of their own
            }
            let code = code_of(&std::fs::read_to_string(f).unwrap());
            deps.extend(crate_paths(&code).into_iter().filter(|d| d != m && mods.contains_key(d)));
        }
    }
    g
}

/// A cycle of `g` as a path that ends where it starts, if there is one.
fn find_cycle(g: &Graph) -> Option<Vec<String>> {
    // 0 unvisited, 1 on the current path, 2 done.
    fn visit(g: &Graph, m: &str, state: &mut BTreeMap<String, u8>, path: &mut Vec<String>) -> Option<Vec<String>> {
        state.insert(m.to_string(), 1);
        path.push(m.to_string());
        for d in &g[m] {
            match state.get(d).copied().unwrap_or(0) {
                1 => {
                    let start = path.iter().position(|p| p == d).unwrap();
                    let mut cycle = path[start..].to_vec();
                    cycle.push(d.clone());
                    return Some(cycle);
                }
                0 => {
                    if let Some(c) = visit(g, d, state, path) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        path.pop();
        state.insert(m.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for m in g.keys() {
        if state.get(m).copied().unwrap_or(0) == 0 {
            if let Some(c) = visit(g, m, &mut state, &mut Vec::new()) {
                return Some(c);
            }
        }
    }
    None
}

#[test]
fn the_top_level_modules_import_one_another_without_a_cycle() {
    let g = graph(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"));
    assert!(g.len() > 10 && g.values().any(|d| !d.is_empty()), "no module graph read: {g:?}");
    if let Some(c) = find_cycle(&g) {
        panic!("import cycle among the top-level modules: {}", c.join(" → "));
    }
}

#[test]
fn the_stores_and_kernels_import_no_stage() {
    let g = graph(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"));
    let stages = ["input", "distance", "medial", "thinning", "zone", "repair", "topology", "vdb", "pipeline", "cache"];
    for below in ["geom", "lattice", "tree", "spatial", "tiles", "store", "voxelset", "progress", "memory"] {
        let Some(deps) = g.get(below) else { continue };
        let up: Vec<_> = deps.iter().filter(|d| stages.contains(&d.as_str())).collect();
        assert!(up.is_empty(), "`{below}` imports the stage(s) {up:?}");
    }
}

#[test]
fn the_reader_finds_every_form_of_path() {
    let code = code_of(
        "use crate::a::B;\nuse crate::{b,c::{D, E}, d::F};\nlet x = crate::e::f(); // crate::g\nmedzone_crate::h\n#[cfg(test)]\nmod tests {\n use crate::i;\n}",
    );
    let got: Vec<_> = crate_paths(&code).into_iter().collect();
    assert_eq!(got, ["a", "b", "c", "d", "e"]);
    let mut g = Graph::new();
    g.insert("x".into(), ["y".to_string()].into());
    g.insert("y".into(), ["z".to_string()].into());
    g.insert("z".into(), BTreeSet::new());
    assert_eq!(find_cycle(&g), None);
    g.get_mut("z").unwrap().insert("x".into());
    assert_eq!(find_cycle(&g).unwrap(), ["x", "y", "z", "x"]);
}
