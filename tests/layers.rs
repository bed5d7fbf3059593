//! The source tree is layered (src/lib.rs, ARCHITECTURE.md): each top-level module may use only the
//! layers below it. This test reads every source file and fails when a `crate::` path reaches a layer
//! its module may not use, when egui appears outside `ui`, or when the mapping core does I/O.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Each top-level module and the other top-level modules it may use. Keep in step with the
/// "May use" line of each module's doc comment and with ARCHITECTURE.md.
const LAYERS: &[(&str, &[&str])] = &[
    // How errors are said (their chain, once): below every layer, usable by all.
    ("report", &[]),
    ("mapping", &[]),
    ("session", &["mapping"]),
    ("logs", &["mapping"]),
    ("export", &["mapping", "session"]),
    ("link", &["mapping", "session"]),
    ("sim", &["mapping", "link"]),
    ("ros2", &["mapping", "session", "link"]),
    // Recordings carry standard ROS 2 channels: the ros2 message structs and schemas.
    ("record", &["mapping", "session", "link", "ros2"]),
    (
        "station",
        &[
            "mapping", "session", "logs", "export", "link", "record", "sim", "ros2",
        ],
    ),
    (
        "ui",
        &[
            "mapping", "session", "logs", "export", "link", "record", "sim", "ros2", "station",
        ],
    ),
    (
        "cli",
        &[
            "mapping", "session", "logs", "export", "link", "record", "sim", "ros2", "station",
            "ui",
        ],
    ),
];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The code of a line: without a `//` comment (doc comments included). Good enough for this tree,
/// whose string literals do not hold `//` followed by `crate::`.
fn code(line: &str) -> &str {
    match line.find("//") {
        Some(i) => &line[..i],
        None => line,
    }
}

/// Every `crate::NAME` in `text`.
fn crate_refs(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("crate::") {
        let before_ok = i == 0 || {
            let c = rest.as_bytes()[i - 1];
            !(c.is_ascii_alphanumeric() || c == b'_')
        };
        rest = &rest[i + "crate::".len()..];
        let name: String = rest
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect();
        if before_ok && !name.is_empty() {
            out.push(name);
        }
    }
    out
}

/// Files under src/ by their top-level module (lib.rs and main.rs are the crate root: left out).
fn sources() -> BTreeMap<String, Vec<(PathBuf, String)>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut by_module: BTreeMap<String, Vec<(PathBuf, String)>> = BTreeMap::new();
    for f in files {
        let rel = f.strip_prefix(&src).unwrap();
        let first = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy();
        let module = first.trim_end_matches(".rs").to_string();
        if module == "lib" || module == "main" {
            continue;
        }
        let text = std::fs::read_to_string(&f).unwrap();
        by_module.entry(module).or_default().push((f, text));
    }
    by_module
}

#[test]
fn every_top_level_module_has_a_layer() {
    let known: Vec<&str> = LAYERS.iter().map(|(m, _)| *m).collect();
    for module in sources().keys() {
        assert!(
            known.contains(&module.as_str()),
            "src/{module} is not in tests/layers.rs LAYERS: give it a layer (and a \"May use\" line)"
        );
    }
}

#[test]
fn no_import_reaches_up() {
    let allowed: BTreeMap<&str, &[&str]> = LAYERS.iter().copied().collect();
    let mut violations = Vec::new();
    for (module, files) in sources() {
        let Some(may_use) = allowed.get(module.as_str()) else {
            continue;
        };
        for (path, text) in files {
            for (n, line) in text.lines().enumerate() {
                for used in crate_refs(code(line)) {
                    if used != module && used != "report" && !may_use.contains(&used.as_str()) {
                        violations.push(format!(
                            "{}:{}: `{module}` may not use `crate::{used}`: {}",
                            path.display(),
                            n + 1,
                            line.trim()
                        ));
                    }
                }
            }
        }
    }
    assert!(
        violations.is_empty(),
        "imports that reach up a layer:\n{}",
        violations.join("\n")
    );
}

#[test]
fn only_the_ui_knows_egui_and_the_mapping_core_does_no_io() {
    let mut violations = Vec::new();
    for (module, files) in sources() {
        let forbidden: &[&str] = match module.as_str() {
            "ui" | "cli" => &[],
            "mapping" => &[
                "egui",
                "eframe",
                "std::fs",
                "std::net",
                "std::thread",
                "zenoh",
                "tokio",
            ],
            _ => &["egui", "eframe"],
        };
        for (path, text) in files {
            for (n, line) in text.lines().enumerate() {
                let code = code(line);
                for word in forbidden {
                    let hit = code.match_indices(word).any(|(i, _)| {
                        let before = code[..i].chars().next_back();
                        let after = code[i + word.len()..].chars().next();
                        let ident =
                            |c: Option<char>| c.is_some_and(|c| c.is_alphanumeric() || c == '_');
                        !ident(before) && !ident(after)
                    });
                    if hit {
                        violations.push(format!(
                            "{}:{}: `{module}` uses `{word}`: {}",
                            path.display(),
                            n + 1,
                            line.trim()
                        ));
                    }
                }
            }
        }
    }
    assert!(violations.is_empty(), "{}", violations.join("\n"));
}

#[test]
fn the_checker_sees_a_reach_up() {
    // The scanner itself: a `use` of a higher layer is found, a comment is not.
    assert_eq!(crate_refs(code("use crate::ui::app::StationApp;")), ["ui"]);
    assert!(crate_refs(code("/// see [`crate::ui`]")).is_empty());
    assert_eq!(
        crate_refs(code(
            "let x = crate::station::live::describe(&e); // crate::ui"
        )),
        ["station"]
    );
    assert!(crate_refs("notcrate::ui").is_empty());
}
