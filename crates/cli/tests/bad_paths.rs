//! A path that is not valid UTF-8 is refused with a clear error, not a panic.

use std::os::unix::ffi::OsStrExt;
use std::process::Command;

#[test]
fn embed_run_refuses_a_path_that_is_not_utf8_without_panicking() {
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp
        .path()
        .join(std::ffi::OsStr::from_bytes(b"bad\xffname"))
        .join("ep");
    let out = Command::new(env!("CARGO_BIN_EXE_dreamitate"))
        .args(["embed", "run", "--episode"])
        .arg(&bad)
        .arg("--out")
        .arg(tmp.path().join("states.json"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    // 101 is a panic; an error the binary reports exits 1.
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("not valid UTF-8"), "{stderr}");
    assert!(!tmp.path().join("states.json").exists());
}
