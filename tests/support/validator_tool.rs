//! The Khronos glTF-Validator the tests run (`tools/gltf-validator`, a pinned npm package
//! driven by `validate.mjs`). Installed on first use with `npm ci`, so that a plain
//! `cargo test` on a fresh machine needs no other step; without Node.js and npm the tests
//! that use it fail with a message saying so (they never pass silently).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The tool's directory, with its `node_modules` installed.
pub fn validator_dir() -> PathBuf {
    static INSTALLED: OnceLock<Result<(), String>> = OnceLock::new();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/gltf-validator");
    let installed = INSTALLED.get_or_init(|| {
        if dir.join("node_modules/gltf-validator").is_dir() {
            return Ok(());
        }
        let out = Command::new("npm")
            .args(["ci", "--no-audit", "--no-fund", "--prefix"])
            .arg(&dir)
            .output()
            .map_err(|e| format!("cannot run npm ({e}): install Node.js 18+ with npm"))?;
        if out.status.success() {
            Ok(())
        } else {
            Err(format!(
                "`npm ci --prefix tools/gltf-validator` failed:\n{}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            ))
        }
    });
    if let Err(e) = installed {
        panic!("the glTF validator is not available: {e}");
    }
    dir
}
