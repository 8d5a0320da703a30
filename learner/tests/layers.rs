//! The learner's layers (docs/design.md §1 "Layers"), checked from the source: every file may
//! name only modules of its own layer or of the layers below it, and the modules of one layer
//! use each other without a cycle. What counts as a use: any `crate::…` path, each name of a
//! `crate::{…}` group, and `super::…` resolved against the module the line stands in (inline
//! `mod … {` blocks included). Also the size limits: no function over 80 lines and no file
//! over 600 lines, test modules left out.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Bottom to top. `lib.rs` and `main.rs` stand above all of them.
const LAYERS: [&str; 8] = ["config", "nn", "rl", "method", "wire", "net", "run", "tools"];

fn src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("listing learner/src") {
        let path = entry.expect("dir entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
    out.sort();
}

/// `method/ppo/tests.rs` → `["method", "ppo", "tests"]`; `mod.rs` is its folder; `lib.rs` → `[]`.
fn module_of(file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src()).expect("file under src");
    let mut parts: Vec<String> = rel.iter().map(|p| p.to_string_lossy().into_owned()).collect();
    let last = parts.pop().expect("file name");
    match last.as_str() {
        "mod.rs" | "lib.rs" | "main.rs" => {}
        name => parts.push(name.trim_end_matches(".rs").to_string()),
    }
    parts
}

/// The line without its `//` comment and string literals, so their text is not read as code.
fn code(line: &str) -> String {
    let mut out = String::new();
    let (mut in_str, mut prev) = (false, ' ');
    let chars: Vec<char> = line.chars().collect();
    for (i, &c) in chars.iter().enumerate() {
        if !in_str && c == '/' && chars.get(i + 1) == Some(&'/') {
            break;
        }
        if c == '"' && prev != '\\' {
            in_str = !in_str;
        } else if !in_str {
            out.push(c);
        }
        prev = c;
    }
    out
}

/// The absolute module paths a line names: `crate::a::b`, `crate::{a, b::c}`, `super::x`.
fn paths_in(line: &str, here: &[String]) -> Vec<Vec<String>> {
    let ident = |s: &str| -> Vec<String> {
        s.split("::")
            .map(|p| p.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect::<String>())
            .take_while(|p| !p.is_empty())
            .collect()
    };
    let mut out = Vec::new();
    for (at, _) in line.match_indices("crate::") {
        if line[..at].ends_with(|c: char| c.is_alphanumeric() || c == '_' || c == '$') {
            continue; // `valex_learner::…` from outside, `$crate`
        }
        let rest = &line[at + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            let inner = group.split('}').next().unwrap_or("");
            out.extend(inner.split(',').map(|s| ident(s.trim())).filter(|p| !p.is_empty()));
        } else {
            out.push(ident(rest));
        }
    }
    for (at, _) in line.match_indices("super::") {
        if line[..at].ends_with("super::") || line[..at].ends_with(|c: char| c.is_alphanumeric() || c == '_') {
            continue; // counted with the first `super::` of a chain
        }
        let mut base = here.to_vec();
        let mut rest = &line[at..];
        while let Some(r) = rest.strip_prefix("super::") {
            base.pop();
            rest = r;
        }
        let tail = if rest.starts_with('{') || rest.starts_with('*') { vec![] } else { ident(rest) };
        base.extend(tail);
        out.push(base);
    }
    out
}

struct Source {
    module: Vec<String>,
    uses: Vec<(usize, Vec<String>)>,
}

/// Each file's module and the paths it names, line by line, tracking inline `mod x {` blocks.
fn sources() -> Vec<(PathBuf, Source)> {
    let mut files = Vec::new();
    rust_files(&src(), &mut files);
    files
        .into_iter()
        .map(|f| {
            let module = module_of(&f);
            let text = std::fs::read_to_string(&f).expect("reading a source file");
            let (mut depth, mut inline): (i64, Vec<(String, i64)>) = (0, Vec::new());
            let mut uses = Vec::new();
            for (i, raw) in text.lines().enumerate() {
                let line = code(raw);
                let here: Vec<String> = module.iter().cloned().chain(inline.iter().map(|(m, _)| m.clone())).collect();
                uses.extend(paths_in(&line, &here).into_iter().map(|p| (i + 1, p)));
                let t = line.trim_start();
                let t = t.strip_prefix("pub(crate) ").or_else(|| t.strip_prefix("pub ")).unwrap_or(t);
                if let Some(name) = t.strip_prefix("mod ").and_then(|r| r.strip_suffix('{')) {
                    inline.push((name.trim().to_string(), depth));
                }
                depth += line.matches('{').count() as i64 - line.matches('}').count() as i64;
                while inline.last().is_some_and(|(_, d)| depth <= *d) {
                    inline.pop();
                }
            }
            (f, Source { module, uses })
        })
        .collect()
}

fn layer(module: &[String]) -> Option<usize> {
    LAYERS.iter().position(|l| module.first().is_some_and(|m| m == l))
}

#[test]
fn every_module_uses_only_its_own_layer_and_the_layers_below() {
    let mut wrong = Vec::new();
    for (file, s) in sources() {
        let Some(mine) = layer(&s.module) else { continue }; // lib.rs, main.rs
        for (line, path) in &s.uses {
            match layer(path) {
                Some(theirs) if theirs <= mine => {}
                other => wrong.push(format!(
                    "{}:{line}: {} (layer {}) uses crate::{} ({})",
                    file.display(),
                    s.module.join("::"),
                    LAYERS[mine],
                    path.join("::"),
                    other.map_or("no layer".to_string(), |l| format!("layer {}", LAYERS[l]))
                )),
            }
        }
    }
    assert!(wrong.is_empty(), "layer order broken (docs/design.md §1):\n{}", wrong.join("\n"));
}

#[test]
fn the_modules_of_a_layer_use_each_other_without_a_cycle() {
    let sources = sources();
    let modules: BTreeSet<Vec<String>> = sources.iter().map(|(_, s)| s.module.clone()).collect();
    // A file's module to the modules it names (the longest known prefix of each path); a folder's
    // mod.rs only declares and re-exports, so edges to and from it are left out.
    let is_folder = |m: &Vec<String>| modules.iter().any(|o| o.len() > m.len() && o.starts_with(m));
    let mut edges: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    for (_, s) in &sources {
        if s.module.is_empty() || is_folder(&s.module) {
            continue;
        }
        for (_, path) in &s.uses {
            let target = (1..=path.len()).rev().map(|n| path[..n].to_vec()).find(|p| modules.contains(p));
            if let Some(t) = target.filter(|t| *t != s.module && !is_folder(t) && !s.module.starts_with(t)) {
                edges.entry(s.module.clone()).or_default().insert(t);
            }
        }
    }
    assert!(edges.values().map(BTreeSet::len).sum::<usize>() > 20, "the scan found too few uses: {edges:?}");
    // Depth-first search; a grey node met again closes a cycle.
    fn visit(
        n: &Vec<String>,
        edges: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>,
        state: &mut BTreeMap<Vec<String>, u8>,
        stack: &mut Vec<Vec<String>>,
    ) -> Option<Vec<String>> {
        state.insert(n.clone(), 1);
        stack.push(n.clone());
        for m in edges.get(n).into_iter().flatten() {
            match state.get(m) {
                Some(1) => {
                    let from = stack.iter().position(|x| x == m).expect("grey node on the stack");
                    return Some(stack[from..].iter().chain([m]).map(|x| x.join("::")).collect());
                }
                Some(_) => {}
                None => {
                    if let Some(c) = visit(m, edges, state, stack) {
                        return Some(c);
                    }
                }
            }
        }
        stack.pop();
        state.insert(n.clone(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for n in edges.keys() {
        if !state.contains_key(n) {
            if let Some(cycle) = visit(n, &edges, &mut state, &mut Vec::new()) {
                panic!("import cycle: {}", cycle.join(" → "));
            }
        }
    }
}

#[test]
fn the_scan_sees_uses_of_each_kind() {
    let here = vec!["method".to_string(), "ppo".to_string(), "tests".to_string()];
    assert_eq!(paths_in("use crate::nn::{Mlp, MlpWork};", &here), vec![vec!["nn".to_string()]]);
    let group = paths_in("use crate::{config::Config, rl::dist};", &here);
    assert_eq!(group, vec![vec!["config".to_string(), "Config".into()], vec!["rl".to_string(), "dist".into()]]);
    assert_eq!(
        paths_in("use super::super::algo::Algo;", &here),
        vec![vec!["method".to_string(), "algo".into(), "Algo".into()]]
    );
    assert!(paths_in(&code("use valex_learner::run::train; // crate::tools"), &here).is_empty());
    assert!(paths_in(&code("let s = \"crate::run\";"), &here).is_empty());
}

/// Lines of `text` outside `#[cfg(test)]` modules, and its functions as (name, first line, lines).
fn measure(text: &str) -> (usize, Vec<(String, usize, usize)>) {
    let lines: Vec<&str> = text.lines().collect();
    let (mut counted, mut fns, mut i) = (0, Vec::new(), 0);
    let indent = |l: &str| l.len() - l.trim_start().len();
    while i < lines.len() {
        let l = lines[i];
        if l.trim() == "#[cfg(test)]" && lines.get(i + 1).is_some_and(|n| n.trim_start().starts_with("mod ")) {
            let next = lines[i + 1];
            if next.trim_end().ends_with(';') {
                i += 2;
                continue;
            }
            let ind = indent(next);
            i += 2;
            while i < lines.len() && !(indent(lines[i]) == ind && lines[i].trim_start().starts_with('}')) {
                i += 1;
            }
            i += 1;
            continue;
        }
        counted += 1;
        let t = code(l);
        let head = t.trim_start();
        let is_fn = [
            "fn ",
            "pub fn ",
            "pub(crate) fn ",
            "pub(super) fn ",
            "async fn ",
            "pub async fn ",
            "const fn ",
            "pub const fn ",
        ]
        .iter()
        .any(|p| head.starts_with(p));
        if is_fn && !head.trim_end().ends_with(';') {
            let ind = indent(l);
            let mut j = i;
            while j < lines.len() && !(j > i && indent(lines[j]) == ind && lines[j].trim_start().starts_with('}')) {
                if j == i && t.trim_end().ends_with('}') {
                    break; // a one-line function
                }
                j += 1;
            }
            let name: String = head
                .split("fn ")
                .nth(1)
                .unwrap_or("")
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            fns.push((name, i + 1, j - i + 1));
        }
        i += 1;
    }
    (counted, fns)
}

#[test]
fn no_function_over_80_lines_and_no_file_over_600_outside_tests() {
    let mut files = Vec::new();
    rust_files(&src(), &mut files);
    let mut over = Vec::new();
    for f in files.iter().filter(|f| f.file_name().is_some_and(|n| n != "tests.rs")) {
        let (lines, fns) = measure(&std::fs::read_to_string(f).expect("reading a source file"));
        if lines > 600 {
            over.push(format!("{}: {lines} lines", f.display()));
        }
        for (name, at, n) in fns.into_iter().filter(|(_, _, n)| *n > 80) {
            over.push(format!("{}:{at}: fn {name} has {n} lines", f.display()));
        }
    }
    assert!(over.is_empty(), "over the limits:\n{}", over.join("\n"));
    let (lines, fns) = measure("fn a() {\n    1;\n}\n#[cfg(test)]\nmod tests {\n    fn b() {}\n}\nfn c() {}\n");
    assert_eq!((lines, fns), (4, vec![("a".to_string(), 1, 3), ("c".to_string(), 8, 1)]));
}

#[test]
fn no_comment_names_a_research_round() {
    // Comments give the reason; which round of the lab's log found it is history (lab/).
    let mut files = Vec::new();
    rust_files(&src(), &mut files);
    let mut found = Vec::new();
    for f in files {
        for (i, line) in std::fs::read_to_string(&f).unwrap().lines().enumerate() {
            let Some(at) = line.find("//") else { continue };
            let words: Vec<&str> = line[at..].split(|c: char| !c.is_alphanumeric()).filter(|w| !w.is_empty()).collect();
            if words.windows(2).any(|w| matches!(w[0], "round" | "rounds") && w[1].chars().all(|c| c.is_ascii_digit()))
            {
                found.push(format!("{}:{}", f.display(), i + 1));
            }
        }
    }
    assert!(found.is_empty(), "comments naming a round: {found:?}");
}
