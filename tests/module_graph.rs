//! The crate's file-level module graph stays acyclic: every `crate::...` and `super::...`
//! path in `src/**/*.rs` (in `use` statements and inline in code, comments and strings
//! excluded) is an edge from its file to the file that defines the module it names, and the
//! graph of those edges must have no cycle.
//!
//! The rules mirror `module_cycles.py` (kept by the team outside the repository), so both
//! agree: a module path `a::b::c` maps to the longest prefix that is a file, `src/a/b/c.rs`
//! or `src/a/b/c/mod.rs`, else `src/a/b.rs` ..., a file's own module path drops a trailing
//! `mod`, `lib` or `main`, self-edges are ignored, and everything from the first
//! `#[cfg(test)] mod NAME {` to the end of a file is test code and not scanned. On top of the
//! script's `use crate::`/`use super::` lines this test also follows grouped imports
//! (`use crate::a::{b, c::D}`) and inline paths (`crate::a::f()`), so it is the stricter of
//! the two.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// One reference: the file it points to, with the line and path text that made it.
#[derive(Debug, Clone)]
struct Edge {
    to: String,
    line: usize,
    path: String,
}

/// The file graph: source file (relative to `src`, `/`-separated) -> its edges.
type Graph = BTreeMap<String, Vec<Edge>>;

fn collect(dir: &Path, root: &Path, out: &mut BTreeMap<String, String>) {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", dir.display()))
        .map(|e| e.expect("directory entry").path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            collect(&p, root, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            let rel = p.strip_prefix(root).expect("under src");
            let rel = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect::<Vec<_>>()
                .join("/");
            let text = std::fs::read_to_string(&p)
                .unwrap_or_else(|e| panic!("cannot read {}: {e}", p.display()));
            out.insert(rel, text);
        }
    }
}

fn module_path(file: &str) -> Vec<String> {
    let stem = file.strip_suffix(".rs").expect(".rs file");
    let mut parts: Vec<String> = stem.split('/').map(str::to_owned).collect();
    if matches!(
        parts.last().map(String::as_str),
        Some("mod" | "lib" | "main")
    ) {
        parts.pop();
    }
    parts
}

fn resolve(parts: &[String], files: &BTreeMap<String, String>) -> Option<String> {
    (1..=parts.len()).rev().find_map(|k| {
        let base = parts[..k].join("/");
        [format!("{base}.rs"), format!("{base}/mod.rs")]
            .into_iter()
            .find(|c| files.contains_key(c))
    })
}

/// The text before the first `#[cfg(test)] mod NAME {` (the script's rule for test code).
fn strip_tests(text: &str) -> &str {
    let mut from = 0;
    while let Some(i) = text[from..].find("#[cfg(test)]") {
        let at = from + i;
        let rest = text[at + "#[cfg(test)]".len()..].trim_start();
        if let Some(rest) = rest.strip_prefix("mod") {
            let name_and_brace = rest.trim_start();
            let name_len = name_and_brace
                .find(|c: char| !(c.is_alphanumeric() || c == '_'))
                .unwrap_or(name_and_brace.len());
            if rest.starts_with(char::is_whitespace)
                && name_len > 0
                && name_and_brace[name_len..].trim_start().starts_with('{')
            {
                return &text[..at];
            }
        }
        from = at + 1;
    }
    text
}

/// `text` with comments and the contents of string and char literals blanked out (newlines
/// kept, so line numbers stay right).
fn code_only(text: &str) -> String {
    let c: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let blank = |ch: char| if ch == '\n' { '\n' } else { ' ' };
    let mut i = 0;
    while i < c.len() {
        let next = c.get(i + 1).copied();
        if c[i] == '/' && next == Some('/') {
            while i < c.len() && c[i] != '\n' {
                out.push(' ');
                i += 1;
            }
        } else if c[i] == '/' && next == Some('*') {
            let mut depth = 0;
            while i < c.len() {
                if c[i] == '/' && c.get(i + 1) == Some(&'*') {
                    depth += 1;
                    out.push_str("  ");
                    i += 2;
                } else if c[i] == '*' && c.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    out.push_str("  ");
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    out.push(blank(c[i]));
                    i += 1;
                }
            }
        } else if c[i] == 'r'
            && (next == Some('"') || next == Some('#'))
            && (i == 0 || !(c[i - 1].is_alphanumeric() || c[i - 1] == '_'))
        {
            // A raw string r"..." or r#"..."#.
            let mut j = i + 1;
            let mut hashes = 0;
            while c.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if c.get(j) != Some(&'"') {
                out.push(c[i]);
                i += 1;
                continue;
            }
            j += 1;
            loop {
                if j >= c.len() {
                    break;
                }
                if c[j] == '"' && (0..hashes).all(|h| c.get(j + 1 + h) == Some(&'#')) {
                    j += 1 + hashes;
                    break;
                }
                j += 1;
            }
            for &ch in &c[i..j.min(c.len())] {
                out.push(blank(ch));
            }
            i = j;
        } else if c[i] == '"' {
            out.push(' ');
            i += 1;
            while i < c.len() && c[i] != '"' {
                if c[i] == '\\' {
                    out.push(' ');
                    i += 1;
                }
                if i < c.len() {
                    out.push(blank(c[i]));
                    i += 1;
                }
            }
            out.push(' ');
            i += 1;
        } else if c[i] == '\'' && (c.get(i + 2) == Some(&'\'') || next == Some('\\')) {
            // A char literal ('x' or '\n', '\u{..}'); a lone quote is a lifetime.
            let mut j = i + 1;
            if c.get(j) == Some(&'\\') {
                j += 2;
            } else {
                j += 1;
            }
            while j < c.len() && c[j] != '\'' {
                j += 1;
            }
            for &ch in &c[i..(j + 1).min(c.len())] {
                out.push(blank(ch));
            }
            i = j + 1;
        } else {
            out.push(c[i]);
            i += 1;
        }
    }
    out
}

fn is_ident(ch: char) -> bool {
    ch.is_alphanumeric() || ch == '_'
}

/// Reads `ident` at `i` (after whitespace); returns it and the index after it.
fn ident_at(c: &[char], mut i: usize) -> Option<(String, usize)> {
    while i < c.len() && c[i].is_whitespace() {
        i += 1;
    }
    let start = i;
    while i < c.len() && is_ident(c[i]) {
        i += 1;
    }
    (i > start).then(|| (c[start..i].iter().collect(), i))
}

/// Skips whitespace and `::`; returns the index after it, if there was a `::`.
fn sep_at(c: &[char], mut i: usize) -> Option<usize> {
    while i < c.len() && c[i].is_whitespace() {
        i += 1;
    }
    (c.get(i) == Some(&':') && c.get(i + 1) == Some(&':')).then_some(i + 2)
}

/// Parses the path (or use tree) starting at `i`, after a `crate` or `super` segment
/// already in `prefix`, pushing every full path it names into `out`.
fn path_tree(c: &[char], i: usize, prefix: Vec<String>, out: &mut Vec<Vec<String>>) -> usize {
    let mut prefix = prefix;
    let mut i = i;
    loop {
        let Some(after_sep) = sep_at(c, i) else {
            out.push(prefix);
            return i;
        };
        let mut j = after_sep;
        while j < c.len() && c[j].is_whitespace() {
            j += 1;
        }
        if c.get(j) == Some(&'{') {
            // A use group: each item is a path tree of its own under the prefix.
            j += 1;
            loop {
                while j < c.len() && (c[j].is_whitespace() || c[j] == ',') {
                    j += 1;
                }
                if j >= c.len() || c[j] == '}' {
                    return j + 1;
                }
                match ident_at(c, j) {
                    Some((seg, k)) => {
                        let mut p = prefix.clone();
                        if seg != "self" {
                            p.push(seg);
                        }
                        j = path_tree(c, k, p, out);
                        // Skip an `as alias`.
                        while j < c.len() && c[j] != ',' && c[j] != '}' {
                            j += 1;
                        }
                    }
                    // `*` or anything else: the prefix itself.
                    None => {
                        out.push(prefix.clone());
                        j += 1;
                    }
                }
            }
        }
        match ident_at(c, j) {
            Some((seg, k)) => {
                prefix.push(seg);
                i = k;
            }
            None => {
                out.push(prefix);
                return j;
            }
        }
    }
}

/// Every `crate::...` / `super::...` path in `code` with its line number, as the module
/// path it names (`super` resolved against `me`).
fn references(code: &str, me: &[String]) -> Vec<(usize, Vec<String>, String)> {
    let c: Vec<char> = code.chars().collect();
    let mut found = Vec::new();
    let mut i = 0;
    while i < c.len() {
        let boundary = i == 0 || !(is_ident(c[i - 1]) || c[i - 1] == ':');
        if !boundary || !(c[i] == 'c' || c[i] == 's') {
            i += 1;
            continue;
        }
        let Some((word, after)) = ident_at(&c, i) else {
            i += 1;
            continue;
        };
        if (word != "crate" && word != "super") || sep_at(&c, after).is_none() {
            i = after.max(i + 1);
            continue;
        }
        let line = 1 + c[..i].iter().filter(|&&ch| ch == '\n').count();
        // `super::super::x` climbs one level per `super`.
        let mut base: Vec<String> = if word == "crate" {
            Vec::new()
        } else {
            me[..me.len().saturating_sub(1)].to_vec()
        };
        let mut j = after;
        if word == "super" {
            while let Some(k) = sep_at(&c, j) {
                match ident_at(&c, k) {
                    Some((w, k2)) if w == "super" => {
                        base.pop();
                        j = k2;
                    }
                    _ => break,
                }
            }
        }
        let mut paths = Vec::new();
        let end = path_tree(&c, j, base, &mut paths);
        let text: String = c[i..end.min(c.len())].iter().collect();
        let text = text.split_whitespace().collect::<Vec<_>>().join(" ");
        for p in paths {
            found.push((line, p, text.clone()));
        }
        i = end.max(i + 1);
    }
    found
}

fn graph(files: &BTreeMap<String, String>) -> Graph {
    let mut g = Graph::new();
    for (file, text) in files {
        let me = module_path(file);
        let code = code_only(strip_tests(text));
        let mut edges: Vec<Edge> = Vec::new();
        for (line, parts, path) in references(&code, &me) {
            if let Some(to) = resolve(&parts, files)
                && to != *file
                && !edges.iter().any(|e| e.to == to)
            {
                edges.push(Edge { to, line, path });
            }
        }
        g.insert(file.clone(), edges);
    }
    g
}

/// Strongly connected components with more than one file (Tarjan).
fn cycles(g: &Graph) -> Vec<Vec<String>> {
    struct State<'a> {
        g: &'a Graph,
        next: usize,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        on: BTreeSet<&'a str>,
        comps: Vec<Vec<String>>,
    }
    fn visit<'a>(s: &mut State<'a>, v: &'a str) {
        s.index.insert(v, s.next);
        s.low.insert(v, s.next);
        s.next += 1;
        s.stack.push(v);
        s.on.insert(v);
        for e in &s.g[v] {
            let w = e.to.as_str();
            if !s.index.contains_key(w) {
                visit(s, w);
                let lw = s.low[w];
                let lv = s.low.get_mut(v).expect("visited");
                *lv = (*lv).min(lw);
            } else if s.on.contains(w) {
                let iw = s.index[w];
                let lv = s.low.get_mut(v).expect("visited");
                *lv = (*lv).min(iw);
            }
        }
        if s.low[v] == s.index[v] {
            let mut comp = Vec::new();
            loop {
                let w = s.stack.pop().expect("on the stack");
                s.on.remove(w);
                comp.push(w.to_owned());
                if w == v {
                    break;
                }
            }
            if comp.len() > 1 {
                comp.sort();
                s.comps.push(comp);
            }
        }
    }
    let mut s = State {
        g,
        next: 0,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        comps: Vec::new(),
    };
    for v in g.keys() {
        if !s.index.contains_key(v.as_str()) {
            visit(&mut s, v);
        }
    }
    s.comps
}

/// One concrete cycle through `comp`'s first file, each step with the line that makes it.
fn witness(g: &Graph, comp: &[String]) -> String {
    let inside: BTreeSet<&str> = comp.iter().map(String::as_str).collect();
    let start = comp[0].as_str();
    // Breadth-first from `start` back to `start`, staying inside the component.
    let mut prev: BTreeMap<&str, (&str, &Edge)> = BTreeMap::new();
    let mut queue = std::collections::VecDeque::from([start]);
    let mut seen = BTreeSet::from([start]);
    let mut closing: Option<(&str, &Edge)> = None;
    while let Some(v) = queue.pop_front() {
        for e in &g[v] {
            if e.to == start {
                closing = Some((v, e));
                break;
            }
            if inside.contains(e.to.as_str()) && seen.insert(e.to.as_str()) {
                prev.insert(e.to.as_str(), (v, e));
                queue.push_back(e.to.as_str());
            }
        }
        if closing.is_some() {
            break;
        }
    }
    let Some((last, edge)) = closing else {
        return format!("(no path back to {start})");
    };
    let mut steps = vec![(last, edge)];
    let mut at = last;
    while at != start {
        let (p, e) = prev[at];
        steps.push((p, e));
        at = p;
    }
    steps.reverse();
    steps
        .iter()
        .map(|(from, e)| format!("  src/{from}:{} `{}` -> src/{}", e.line, e.path, e.to))
        .collect::<Vec<_>>()
        .join("\n")
}

fn report(g: &Graph) -> Option<String> {
    let comps = cycles(g);
    (!comps.is_empty()).then(|| {
        comps
            .iter()
            .map(|c| {
                format!(
                    "cycle of {} files: {}\n{}",
                    c.len(),
                    c.join(", "),
                    witness(g, c)
                )
            })
            .collect::<Vec<_>>()
            .join("\n")
    })
}

#[test]
fn the_module_graph_of_src_is_acyclic() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = BTreeMap::new();
    collect(&root, &root, &mut files);
    assert!(files.contains_key("lib.rs"), "no src/lib.rs under {root:?}");
    let g = graph(&files);
    let edges: usize = g.values().map(Vec::len).sum();
    // A scanner that finds nothing would pass vacuously.
    assert!(edges > 100, "only {edges} module references found in src");
    if let Some(r) = report(&g) {
        panic!("import cycles among the files of src/ (move the shared items down a layer):\n{r}");
    }
}

/// The top-level modules of `src/`, lowest layer first. A module may import from its own
/// files and from the layers below it, never from its own layer or above. Keep in step with
/// the picture in `src/lib.rs`.
const LAYERS: &[&[&str]] = &[
    &[
        "lib",
        "main",
        "control",
        "flight_settings",
        "trajectory_config",
        "atomic_file",
        "sitl",
    ],
    &["link"],
    &["flightlog"],
    &["params", "vehicle", "supervisor", "trajectory"],
    &["config", "pilot"],
    &["session"],
    &["service", "sim"],
    &["report"],
    &["cli"],
];

/// The top-level module of a file of `src/` (`link` for `link/tap.rs`, `lib` for `lib.rs`).
fn top_module(file: &str) -> &str {
    let first = file.split('/').next().expect("a path");
    first.strip_suffix(".rs").unwrap_or(first)
}

fn layer(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// Every edge that goes sideways or up the layers, and every module missing from `LAYERS`.
fn layering_violations(g: &Graph) -> Vec<String> {
    let mut out = Vec::new();
    for (from, edges) in g {
        let m = top_module(from);
        let Some(lf) = layer(m) else {
            out.push(format!("src/{from}: module `{m}` is in no layer of LAYERS"));
            continue;
        };
        for e in edges {
            let to = top_module(&e.to);
            if to == m {
                continue;
            }
            match layer(to) {
                Some(lt) if lt < lf => {}
                Some(_) => out.push(format!(
                    "src/{from}:{} `{}` -> src/{}: `{m}` must not import `{to}` (same layer or above)",
                    e.line, e.path, e.to
                )),
                None => {} // reported as a file of its own module
            }
        }
    }
    out
}

#[test]
fn each_layer_imports_only_from_the_layers_below() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = BTreeMap::new();
    collect(&root, &root, &mut files);
    let g = graph(&files);
    let v = layering_violations(&g);
    assert!(
        v.is_empty(),
        "imports against the layers (invert the dependency or move the item down):\n{}",
        v.join("\n")
    );
}

#[test]
fn an_upward_import_breaks_the_layering() {
    // The two inversions this rule keeps in place: the link reaching up into the flight log,
    // and the parameters into the configuration files.
    let files = synthetic(&[
        (
            "lib.rs",
            "pub mod link;\npub mod flightlog;\npub mod params;\npub mod config;\n",
        ),
        ("link/mod.rs", "pub mod transport;\npub mod tap;\n"),
        ("link/tap.rs", "pub trait FrameTap {}\n"),
        (
            "link/transport.rs",
            "use crate::link::tap::FrameTap;\nfn f(_: crate::flightlog::tlog::TlogSink) {}\n",
        ),
        ("flightlog/mod.rs", "pub mod tlog;\n"),
        (
            "flightlog/tlog.rs",
            "impl crate::link::tap::FrameTap for TlogSink {}\n",
        ),
        ("params/mod.rs", "pub mod cli;\n"),
        ("params/cli.rs", "use crate::config::documented_toml;\n"),
        ("config.rs", "use crate::params::cli;\n"),
        ("newcomer.rs", "use crate::link::tap::FrameTap;\n"),
    ]);
    let v = layering_violations(&graph(&files));
    assert_eq!(v.len(), 3, "{v:#?}");
    let has = |needle: &str| v.iter().any(|l| l.contains(needle));
    assert!(
        has(
            "src/link/transport.rs:2 `crate::flightlog::tlog::TlogSink` -> src/flightlog/tlog.rs: \
             `link` must not import `flightlog`"
        ),
        "{v:#?}"
    );
    assert!(has("src/params/cli.rs:1"), "{v:#?}");
    assert!(has("`params` must not import `config`"), "{v:#?}");
    assert!(
        has("src/newcomer.rs: module `newcomer` is in no layer"),
        "{v:#?}"
    );
}

fn synthetic(files: &[(&str, &str)]) -> BTreeMap<String, String> {
    files
        .iter()
        .map(|(p, t)| ((*p).to_owned(), (*t).to_owned()))
        .collect()
}

#[test]
fn a_cycle_through_use_groups_and_inline_paths_is_found() {
    let files = synthetic(&[
        ("lib.rs", "pub mod a;\npub mod b;\npub mod c;\n"),
        ("a.rs", "use crate::{b::Thing, c};\n"),
        ("b/mod.rs", "pub mod leaf;\n"),
        ("b/leaf.rs", "fn f() {\n    super::super::c::g();\n}\n"),
        ("c.rs", "fn g() -> u8 {\n    crate::a::H\n}\n"),
    ]);
    let g = graph(&files);
    let r = report(&g).expect("a cycle");
    assert!(r.contains("cycle of 2 files: a.rs, c.rs"), "{r}");
    assert!(r.contains("src/c.rs:2 `crate::a::H` -> src/a.rs"), "{r}");
    // The group reached both b/mod.rs and c.rs; `super::super` climbed to the crate root.
    let to = |f: &str| g[f].iter().map(|e| e.to.clone()).collect::<Vec<_>>();
    assert_eq!(to("a.rs"), ["b/mod.rs", "c.rs"]);
    assert_eq!(to("b/leaf.rs"), ["c.rs"]);
}

#[test]
fn comments_strings_and_test_modules_are_not_edges() {
    let files = synthetic(&[
        ("lib.rs", "pub mod a;\npub mod b;\n"),
        ("a.rs", "use crate::b::X;\n"),
        (
            "b.rs",
            concat!(
                "//! See [`crate::a`].\n",
                "/* crate::a::Y /* nested */ crate::a */\n",
                "const S: &str = \"crate::a::Z\";\n",
                "const R: &str = r#\"crate::a::W\"#;\n",
                "const Q: char = '\"'; fn f<'x>(_: &'x str) {}\n",
                "#[cfg(test)]\nmod tests {\n    use crate::a::T;\n}\n",
            ),
        ),
    ]);
    let g = graph(&files);
    assert!(report(&g).is_none(), "{:?}", g["b.rs"]);
    assert_eq!(g["a.rs"].len(), 1);
    assert!(g["b.rs"].is_empty(), "{:?}", g["b.rs"]);
}
