//! Golden vectors, both directions (see `valex_protocol::golden`).

use std::path::PathBuf;

use valex_protocol::{decode_any, golden, peek_header, AnyMessage, Kind};

fn dir(side: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/golden").join(side)
}

#[test]
fn rust_golden_files_are_current() {
    for (name, msg) in golden::samples() {
        let bin = std::fs::read(dir("rust").join(format!("{name}.bin"))).expect("golden file");
        assert_eq!(bin, msg.encode(), "{name}.bin is stale: run `cargo run -p valex-protocol --example golden`");
        let json: AnyMessage =
            serde_json::from_slice(&std::fs::read(dir("rust").join(format!("{name}.json"))).unwrap()).unwrap();
        assert_eq!(json, msg, "{name}.json is stale");
    }
}

#[test]
fn python_messages_decode_to_their_json_and_reencode_identically() {
    let mut kinds = Vec::new();
    let mut entries: Vec<_> = std::fs::read_dir(dir("py")).unwrap().flatten().map(|e| e.path()).collect();
    entries.sort();
    for path in entries.iter().filter(|p| p.extension().is_some_and(|e| e == "bin")) {
        let bin = std::fs::read(path).unwrap();
        let decoded = decode_any(&bin).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let expected: AnyMessage =
            serde_json::from_slice(&std::fs::read(path.with_extension("json")).unwrap()).unwrap();
        assert_eq!(decoded, expected, "{}", path.display());
        assert_eq!(decoded.encode(), bin, "{} re-encodes differently", path.display());
        kinds.push(peek_header(&bin).unwrap().kind);
    }
    for k in
        [Kind::Hello, Kind::Rollout, Kind::Weights, Kind::EpisodeStats, Kind::Control, Kind::EnvRequest, Kind::EnvReply]
    {
        assert!(kinds.contains(&k), "no Python golden message of kind {k:?}");
    }
}
