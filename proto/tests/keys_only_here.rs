//! The invariant "only `proto::keys` builds a key" (ARCHITECTURE.md), kept by a scan: no
//! source file of a crate other than `proto/src/keys.rs` holds a string literal that
//! starts a Proxemap key (`"proxemap/<site>/...`). The cross-process tests in `tests/` are
//! exempt: they use keys as a user outside the repo does, written out.

use std::path::{Path, PathBuf};

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("read_dir").flatten() {
        let p = e.path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Literals starting `"proxemap/` with at least one more `/` before their closing quote.
fn key_literals(text: &str) -> Vec<String> {
    let mut found = Vec::new();
    for (i, _) in text.match_indices("\"proxemap/") {
        let rest = &text[i + 1..];
        let end = rest[1..].find('"').map_or(rest.len(), |e| e + 1);
        let lit = &rest[..end];
        if lit["proxemap/".len()..].contains('/') {
            found.push(lit.to_string());
        }
    }
    found
}

#[test]
fn the_scan_finds_a_key_literal_and_passes_a_label() {
    assert_eq!(key_literals(r#"let k = format!("proxemap/{site}/heatmap/1s");"#), ["proxemap/{site}/heatmap/1s"]);
    assert!(key_literals(r#"let label = format!("proxemap/{}", v);"#).is_empty());
}

#[test]
fn no_crate_but_proto_writes_a_key_literal() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("workspace").to_path_buf();
    let mut files = Vec::new();
    for e in std::fs::read_dir(&root).expect("workspace").flatten() {
        let src = e.path().join("src");
        if e.file_name() != "tests" && e.file_name() != "target" && src.is_dir() {
            rust_files(&src, &mut files);
        }
    }
    assert!(files.len() > 50, "the scan found only {} files under {}", files.len(), root.display());
    let keys_rs = root.join("proto/src/keys.rs");
    let offenders: Vec<String> = files
        .iter()
        .filter(|f| **f != keys_rs)
        .flat_map(|f| {
            let text = std::fs::read_to_string(f).expect("read");
            key_literals(&text).into_iter().map(move |k| format!("{}: {k}", f.display()))
        })
        .collect();
    assert!(offenders.is_empty(), "key literals outside proto::keys:\n{}", offenders.join("\n"));
}
