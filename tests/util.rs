//! Test helpers: a temporary folder, the `qbc` binary, generated logs and the shared fixtures.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use qbc_sim::example::{Drive, ExampleLog, write_example};

/// A temporary folder removed on drop.
pub struct Dir(tempfile::TempDir);

impl Dir {
    pub fn new() -> Dir {
        Dir(tempfile::tempdir().expect("temp dir"))
    }
    pub fn path(&self, name: &str) -> PathBuf {
        self.0.path().join(name)
    }
}

/// Runs `qbc` with `args`.
pub fn qbc(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_qbc"));
    for a in args {
        cmd.arg(a);
    }
    cmd.output().expect("run qbc")
}

/// Runs `qbc` and expects success; returns stdout.
pub fn qbc_ok(args: &[&dyn AsRef<std::ffi::OsStr>]) -> String {
    let out = qbc(args);
    assert!(
        out.status.success(),
        "qbc failed ({:?}):\n{}\n{}",
        out.status,
        text(&out.stdout),
        text(&out.stderr)
    );
    text(&out.stdout)
}

/// Starts `qbc` with `args` (stderr kept), waits (at most two minutes) until `ready`, then
/// interrupts it as a terminal's Ctrl-C would (SIGINT) and returns how it ended.
pub fn interrupt_when(args: &[&dyn AsRef<std::ffi::OsStr>], ready: impl Fn() -> bool) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_qbc"));
    for a in args {
        cmd.arg(a);
    }
    let mut child = (cmd.stdout(std::process::Stdio::null()))
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn qbc");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while !ready() && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    if !ready() {
        let _ = child.kill();
        let out = child.wait_with_output().expect("wait");
        panic!("not ready in time: {}", text(&out.stderr));
    }
    let kill = Command::new("kill")
        .arg("-INT")
        .arg(child.id().to_string())
        .status()
        .expect("kill");
    assert!(kill.success());
    child.wait_with_output().expect("wait")
}

pub fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// Parses JSON printed by `qbc ... --json`.
pub fn json(stdout: &str) -> serde_json::Value {
    serde_json::from_str(stdout).unwrap_or_else(|e| panic!("not JSON ({e}):\n{stdout}"))
}

/// Writes the example recording with `drives` to `path`.
pub fn example(path: &Path, drives: &[Drive]) -> ExampleLog {
    write_example(path, drives).expect("write example log")
}

/// The shared fixtures folder, if `QBC_FIXTURES` names one. When it is set, the folder must
/// hold the fixtures (CI sets it); when unset the fixture tests say they were skipped.
pub fn fixtures() -> Option<PathBuf> {
    match std::env::var_os("QBC_FIXTURES") {
        None => {
            eprintln!("QBC_FIXTURES is not set: fixture tests SKIPPED (CI sets it)");
            None
        }
        Some(dir) => {
            let dir = PathBuf::from(dir);
            assert!(
                dir.join("ros2_jpeg.truth.json").is_file(),
                "QBC_FIXTURES={} holds no fixtures",
                dir.display()
            );
            Some(dir)
        }
    }
}

/// Reads a truth file.
pub fn truth(dir: &Path, stem: &str) -> serde_json::Value {
    let path = dir.join(format!("{stem}.truth.json"));
    serde_json::from_slice(&std::fs::read(&path).expect("truth file")).expect("truth JSON")
}
