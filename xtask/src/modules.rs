//! The module graph of each crate, read from its sources, and its cycles.
//!
//! An edge `a -> b` means a non-comment line of module `a` (outside its `#[cfg(test)]` tail)
//! names `crate::b…` or `super::b…`. Modules are files: `src/x.rs` and `src/x/mod.rs` are
//! `x`, `src/x/y.rs` is `x::y`, and a path resolves to the deepest file it names. An edge
//! between a module and its own parent or child is not counted (a parent declares its
//! children; a child may use its parent's items). Doc links are comments and so no edge.
//!
//! This is a reading of the text, not of rustc's name resolution: a `use` through a
//! re-export is an edge to the re-exporting module, which is where the dependency shows.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A crate's modules (`::`-joined paths, the crate root as the empty string) and the edges
/// between them.
#[derive(Debug, Default)]
pub struct Graph {
    /// `from -> {to}`.
    pub edges: BTreeMap<String, BTreeSet<String>>,
}

/// The `.rs` files under `src`, outside `src/bin`, as (module path, file).
fn module_files(src: &Path) -> std::io::Result<Vec<(Vec<String>, PathBuf)>> {
    let mut out = Vec::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let mut entries: Vec<_> = std::fs::read_dir(&dir)?.collect::<Result<_, _>>()?;
        entries.sort_by_key(std::fs::DirEntry::file_name);
        for e in entries {
            let p = e.path();
            if p.is_dir() {
                if p != src.join("bin") {
                    stack.push(p);
                }
                continue;
            }
            if p.extension().is_none_or(|x| x != "rs") {
                continue;
            }
            let rel = p.strip_prefix(src).expect("under src").with_extension("");
            let mut parts: Vec<String> = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            if matches!(
                parts.last().map(String::as_str),
                Some("mod" | "lib" | "main")
            ) {
                parts.pop();
            }
            out.push((parts, p));
        }
    }
    Ok(out)
}

/// The identifiers of the `::` path at the start of `text`.
fn path_segments(text: &str) -> Vec<String> {
    text.split("::")
        .map(|seg| {
            seg.chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect::<String>()
        })
        .take_while(|s| !s.is_empty())
        .collect()
}

/// The in-crate paths that `body` (of module `module`) names: every `crate::…` and chain of
/// `super::…`, with `{…}` groups expanded one level (each item's leading path).
fn referenced_paths(body: &str, module: &[String]) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let bytes = body.as_bytes();
    let mut at = 0;
    while at < body.len() {
        let rest = &body[at..];
        let (base, len) = if rest.starts_with("crate::") {
            (Vec::new(), "crate::".len())
        } else if rest.starts_with("super::") {
            let mut base = module.to_vec();
            let mut len = 0;
            while body[at + len..].starts_with("super::") {
                base.pop();
                len += "super::".len();
            }
            (base, len)
        } else {
            at += rest.chars().next().map_or(1, char::len_utf8);
            continue;
        };
        // `edf_crate::x`, `other_super::x` and `a::super::x` are not this crate's paths.
        let glued = at > 0 && {
            let c = bytes[at - 1];
            c.is_ascii_alphanumeric() || c == b'_' || c == b':'
        };
        let start = at + len;
        at = start;
        if glued {
            continue;
        }
        let tail = body[start..].trim_start();
        if let Some(group) = tail.strip_prefix('{') {
            let mut depth = 1;
            let mut item = String::new();
            for c in group.chars() {
                match c {
                    '{' => depth += 1,
                    '}' => depth -= 1,
                    _ => {}
                }
                if depth == 0 || (depth == 1 && c == ',') {
                    let mut p = base.clone();
                    p.extend(path_segments(item.trim()));
                    out.push(p);
                    item.clear();
                    if depth == 0 {
                        break;
                    }
                } else {
                    item.push(c);
                }
            }
        } else {
            let mut p = base;
            p.extend(path_segments(&body[start..]));
            out.push(p);
        }
    }
    out
}

/// The longest prefix of `path` that is a module of `modules`.
fn deepest<'a>(modules: &'a BTreeSet<Vec<String>>, path: &[String]) -> Option<&'a Vec<String>> {
    (1..=path.len())
        .rev()
        .find_map(|n| modules.get(&path[..n].to_vec()))
}

/// Reads the module graph of the crate whose sources are under `src`.
///
/// # Errors
/// A file or directory that cannot be read.
pub fn graph(src: &Path) -> std::io::Result<Graph> {
    let files = module_files(src)?;
    let modules: BTreeSet<Vec<String>> = files.iter().map(|(m, _)| m.clone()).collect();
    let mut g = Graph::default();
    for (module, file) in &files {
        let text = std::fs::read_to_string(file)?;
        let body: String = text
            .split("#[cfg(test)]")
            .next()
            .unwrap_or("")
            .lines()
            .filter(|l| !l.trim_start().starts_with("//"))
            .collect::<Vec<_>>()
            .join("\n");
        for path in referenced_paths(&body, module) {
            let Some(to) = deepest(&modules, &path) else {
                continue;
            };
            if !(to.starts_with(module) || module.starts_with(to)) {
                g.edges
                    .entry(module.join("::"))
                    .or_default()
                    .insert(to.join("::"));
            }
        }
    }
    Ok(g)
}

/// The strongly connected components of more than one module (each a cycle), sorted.
pub fn cycles(g: &Graph) -> Vec<Vec<String>> {
    // Tarjan's algorithm, iterative over a small graph.
    struct State<'a> {
        g: &'a Graph,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        on_stack: BTreeSet<&'a str>,
        out: Vec<Vec<String>>,
    }
    fn visit<'a>(s: &mut State<'a>, v: &'a str) {
        let i = s.index.len();
        s.index.insert(v, i);
        s.low.insert(v, i);
        s.stack.push(v);
        s.on_stack.insert(v);
        if let Some(next) = s.g.edges.get(v) {
            for w in next {
                let w = w.as_str();
                if !s.index.contains_key(w) {
                    visit(s, w);
                    let lw = s.low[w];
                    let lv = s.low.get_mut(v).expect("visited");
                    *lv = (*lv).min(lw);
                } else if s.on_stack.contains(w) {
                    let iw = s.index[w];
                    let lv = s.low.get_mut(v).expect("visited");
                    *lv = (*lv).min(iw);
                }
            }
        }
        if s.low[v] == s.index[v] {
            let mut scc = Vec::new();
            while let Some(w) = s.stack.pop() {
                s.on_stack.remove(w);
                scc.push(w.to_string());
                if w == v {
                    break;
                }
            }
            if scc.len() > 1 {
                scc.sort();
                s.out.push(scc);
            }
        }
    }
    let mut s = State {
        g,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on_stack: BTreeSet::new(),
        out: Vec::new(),
    };
    for v in g.edges.keys() {
        if !s.index.contains_key(v.as_str()) {
            visit(&mut s, v);
        }
    }
    s.out.sort();
    s.out
}

/// The graph between top-level modules: each edge of `g` from the first segment of its source
/// to the first segment of its target, when the two differ (`a::x -> b::y` is `a -> b`).
pub fn top_level(g: &Graph) -> Graph {
    let first = |m: &str| m.split("::").next().unwrap_or("").to_string();
    let mut out = Graph::default();
    for (from, tos) in &g.edges {
        for to in tos {
            let (a, b) = (first(from), first(to));
            if a != b && !a.is_empty() && !b.is_empty() {
                out.edges.entry(a).or_default().insert(b);
            }
        }
    }
    out
}

/// Every crate under `root/crates` with a module cycle, as (crate, cycles): the cycles between
/// files, then those between top-level modules (`a::x -> b -> a::y` is one there).
///
/// # Errors
/// A file or directory that cannot be read.
pub fn workspace_cycles(root: &Path) -> std::io::Result<Vec<(String, Vec<Vec<String>>)>> {
    let mut out = Vec::new();
    let mut crates: Vec<_> = std::fs::read_dir(root.join("crates"))?.collect::<Result<_, _>>()?;
    crates.sort_by_key(std::fs::DirEntry::file_name);
    for c in crates {
        let src = c.path().join("src");
        if !src.is_dir() {
            continue;
        }
        let g = graph(&src)?;
        let mut found = cycles(&g);
        for c in cycles(&top_level(&g)) {
            if !found.contains(&c) {
                found.push(c);
            }
        }
        if !found.is_empty() {
            out.push((c.file_name().to_string_lossy().into_owned(), found));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, rel: &str, text: &str) {
        let p = dir.join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, text).unwrap();
    }

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("xtask-modules-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn finds_cycles_between_files_and_between_top_level_modules() {
        let d = tmp("cycle");
        write(&d, "lib.rs", "mod a;\nmod b;\nmod c;\n");
        write(&d, "a.rs", "use crate::b::Thing;\n");
        write(
            &d,
            "b.rs",
            "pub struct Thing;\nuse crate::{\n    c::{g, h},\n};\n",
        );
        write(&d, "c/mod.rs", "mod d;\n");
        write(
            &d,
            "c/d.rs",
            "use super::super::a;\n/// [`crate::b`] in a doc link\n",
        );
        let g = graph(&d).unwrap();
        // Between files: a -> b -> c and c::d -> a, no cycle; between top-level modules,
        // c::d is c and a -> b -> c -> a is one.
        assert!(cycles(&g).is_empty(), "{g:?}");
        assert_eq!(cycles(&top_level(&g)), vec![vec!["a", "b", "c"]]);
        write(&d, "c/e.rs", "use super::d;\n");
        write(&d, "c/d.rs", "use super::e;\n");
        let g = graph(&d).unwrap();
        assert_eq!(cycles(&g), vec![vec!["c::d", "c::e"]]);
        assert!(cycles(&top_level(&g)).is_empty());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn parents_children_doc_links_tests_and_other_crates_are_no_edges() {
        let d = tmp("none");
        write(&d, "lib.rs", "mod a;\nmod b;\n");
        write(
            &d,
            "a/mod.rs",
            "mod x;\nuse crate::a::x::Y;\n// crate::b::Z\n",
        );
        write(&d, "a/x.rs", "use super::Q;\npub struct Y;\n");
        write(
            &d,
            "b.rs",
            "use crate::a::x::Y;\nuse edf_crate::a::W;\n#[cfg(test)]\nmod t { use crate::b; }\n",
        );
        write(
            &d,
            "a/more.rs",
            "use other_crate::b::Z;\n#[cfg(test)]\nmod t { use crate::b::Z; }\n",
        );
        let g = graph(&d).unwrap();
        assert!(cycles(&g).is_empty(), "{g:?}");
        assert_eq!(
            g.edges.get("b").unwrap().iter().collect::<Vec<_>>(),
            ["a::x"]
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn the_workspace_has_no_module_cycle() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
        let found = workspace_cycles(root).unwrap();
        assert!(found.is_empty(), "module cycles: {found:?}");
    }
}
