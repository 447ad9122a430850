//! Helpers for the end-to-end tests in `tests/tests/`: they drive the built binaries from
//! outside, as a user would.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().map(Path::to_path_buf).unwrap_or_default()
}

/// The `scq` binary of the profile these tests were built with, built once per test process
/// (`cargo build --profile P --workspace --bins --tests`): under README's test command
/// (`--profile test-release`) the binaries in `target/test-release`, under `cargo test
/// --release` those in `target/release`. A debug build of the tests runs release binaries.
/// With `SCQ_BINARIES=DIR` set, the binaries already built in `DIR` instead, unbuilt (how
/// `scripts/build-pgo --check` tests the binaries it built).
pub fn scq() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        if let Some(dir) = std::env::var_os("SCQ_BINARIES").filter(|d| !d.is_empty()) {
            let bin = PathBuf::from(dir).join("scq");
            assert!(bin.is_file(), "SCQ_BINARIES names {}, which holds no scq binary", bin.display());
            return bin;
        }
        // A test harness lives in `<target>/<profile>/deps/`; anywhere else, the release
        // binaries of the workspace's own target folder.
        let exe = std::env::current_exe().ok();
        let profile_dir = exe.as_deref().and_then(Path::parent).and_then(Path::parent);
        let target = profile_dir.and_then(Path::parent).map_or_else(|| workspace().join("target"), Path::to_path_buf);
        let profile = match profile_dir.and_then(Path::file_name).and_then(|n| n.to_str()) {
            Some("debug") | None => "release",
            Some(name) => name,
        };
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let status = Command::new(cargo)
            // `--tests` as well: the same feature set as the test command (dev-dependencies
            // unify features), so under it this finds the binary already built instead of
            // rebuilding the workspace a second way.
            .args(["build", "--profile", profile, "--quiet", "--workspace", "--bins", "--tests"])
            .env("CARGO_TARGET_DIR", &target)
            .current_dir(workspace())
            .status()
            .expect("cannot run cargo build");
        assert!(status.success(), "cargo build --profile {profile} --workspace failed");
        target.join(profile).join("scq")
    })
}

/// A fresh empty folder for one test.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("scq-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("cannot create a scratch folder");
    dir
}

/// Runs `scq` with `args`.
pub fn run(args: &[&str]) -> Output {
    Command::new(scq()).args(args).output().expect("cannot run scq")
}

/// Runs `scq` and asserts success; returns stdout.
pub fn run_ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(
        out.status.success(),
        "scq {args:?} failed:\nstdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Reads a JSON file.
pub fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{} is not JSON: {e}", path.display()))
}

/// Whether process `pid` is alive (a zombie nobody reaped is not).
pub fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| !s.rsplit(')').next().unwrap_or("").trim_start().starts_with('Z'))
        .unwrap_or(false)
}

/// The short test protocol the end-to-end comparisons share: 10 starting configurations, a
/// test point every 100 episodes, 2 repeats each.
pub const SHORT_PROTOCOL: [&str; 6] =
    ["--set", "starts.count=10", "--set", "schedule.test_interval=100", "--set", "schedule.test_repeats=2"];

/// A spawned `scq` that is SIGKILLed if the test ends before it does (a failed assertion, a
/// panic): a failing test leaves nothing running. The processes a `scq launch` started die
/// with it (they ask for SIGKILL when their parent dies).
pub struct Spawned(Option<std::process::Child>);

impl Spawned {
    /// Spawns `command`.
    pub fn new(command: &mut Command) -> Spawned {
        Spawned(Some(command.spawn().expect("cannot run scq")))
    }

    /// Waits for the end and collects what was piped.
    pub fn wait_with_output(mut self) -> std::io::Result<Output> {
        self.0.take().expect("a spawned scq is waited for once").wait_with_output()
    }
}

impl std::ops::Deref for Spawned {
    type Target = std::process::Child;
    fn deref(&self) -> &std::process::Child {
        self.0.as_ref().expect("a spawned scq is waited for once")
    }
}

impl std::ops::DerefMut for Spawned {
    fn deref_mut(&mut self) -> &mut std::process::Child {
        self.0.as_mut().expect("a spawned scq is waited for once")
    }
}

impl Drop for Spawned {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            if let Ok(None) = child.try_wait() {
                let _ = child.kill();
            }
            let _ = child.wait();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A test that fails while its child runs (here: drops the guard unwaited) leaves no
    /// process behind; a child that ended is only reaped.
    #[test]
    fn a_spawned_process_does_not_outlive_its_guard() {
        let running = Spawned::new(Command::new("sleep").arg("30"));
        let pid = running.id();
        assert!(alive(pid));
        drop(running);
        assert!(!alive(pid), "the guard left process {pid} running");
        let mut ended = Spawned::new(&mut Command::new("true"));
        while ended.try_wait().expect("cannot wait").is_none() {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        drop(ended);
    }
}
