//! Writes the Rust golden messages: `cargo run -p valex-protocol --example golden [-- DIR]`
//! (default `tests/golden/rust` at the workspace root).

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/golden/rust"));
    std::fs::create_dir_all(&dir)?;
    for (name, msg) in valex_protocol::golden::samples() {
        std::fs::write(dir.join(format!("{name}.bin")), msg.encode())?;
        std::fs::write(dir.join(format!("{name}.json")), serde_json::to_string_pretty(&msg)? + "\n")?;
        println!("wrote {}", dir.join(name).display());
    }
    Ok(())
}
