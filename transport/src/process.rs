//! What every scq process does the same way: read its configuration file, log into its own
//! file (iceoryx2's log lines included), pin itself to a CPU if asked.

use std::path::Path;

use serde::de::DeserializeOwned;

/// Reads a process configuration (JSON) written by `scq launch`.
pub fn read_config<T: DeserializeOwned>(path: &Path) -> Result<T, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
}

/// Sends this process's tracing output — and iceoryx2's, which logs through `tracing` — to
/// `log` (appending). The guard must live until the process ends.
pub fn init_logging(log: &Path) -> Result<tracing_appender::non_blocking::WorkerGuard, String> {
    let dir = log.parent().unwrap_or_else(|| Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .map_err(|e| format!("cannot open log {}: {e}", log.display()))?;
    let (writer, guard) = tracing_appender::non_blocking(file);
    let filter = tracing_subscriber::EnvFilter::try_from_env("SCQ_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(false)
        .with_writer(writer)
        .try_init()
        .map_err(|e| e.to_string())?;
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
    Ok(guard)
}

/// The common `main` of the scq processes: `PROGRAM --config FILE`; reads the configuration,
/// starts logging into the file it names, pins the process if asked, dies with its parent,
/// runs `body`, and logs the outcome.
pub fn main_with_config<T>(body: impl FnOnce(&T) -> Result<(), String>) -> std::process::ExitCode
where
    T: DeserializeOwned + HasProcessCommon,
{
    let args: Vec<String> = std::env::args().collect();
    let program = args.first().cloned().unwrap_or_else(|| "scq-process".into());
    let fail = |e: String| {
        eprintln!("{program}: {e}");
        std::process::ExitCode::FAILURE
    };
    let path = match args.as_slice() {
        [_, flag, path] if flag == "--config" => std::path::PathBuf::from(path),
        _ => return fail("usage: --config FILE (this process is started by `scq launch`)".into()),
    };
    let cfg: T = match read_config(&path) {
        Ok(c) => c,
        Err(e) => return fail(e),
    };
    let _guard = match init_logging(cfg.log()) {
        Ok(g) => g,
        Err(e) => return fail(e),
    };
    // If `scq launch` dies, so does this process.
    let parent = nix::unistd::getppid();
    if let Err(e) = nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGKILL) {
        tracing::warn!("cannot ask to die with the parent: {e}");
    }
    if nix::unistd::getppid() != parent {
        tracing::error!("the launcher is gone");
        return std::process::ExitCode::FAILURE;
    }
    if let Some(cpu) = cfg.wait().pin_cpu {
        match crate::pin_to_cpu(cpu) {
            Ok(()) => tracing::info!(cpu, "pinned"),
            Err(e) => tracing::warn!("cannot pin to a cpu: {e}"),
        }
    }
    match body(&cfg) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e}");
            fail(e)
        }
    }
}

/// What [`main_with_config`] needs of every process configuration.
pub trait HasProcessCommon {
    /// The log file.
    fn log(&self) -> &Path;
    /// How to wait (and where to pin).
    fn wait(&self) -> &crate::WaitConfig;
}

/// The calling thread's context switches so far (a process's loop runs on its main thread),
/// voluntary (it blocked) and involuntary (it was preempted, or a yield handed the core
/// over), from `/proc/thread-self/status`; `None` where that file does not say.
pub fn context_switches() -> Option<(u64, u64)> {
    let status = std::fs::read_to_string("/proc/thread-self/status").ok()?;
    let field =
        |name: &str| status.lines().find_map(|l| l.strip_prefix(name)).and_then(|v| v.trim().parse::<u64>().ok());
    Some((field("voluntary_ctxt_switches:")?, field("nonvoluntary_ctxt_switches:")?))
}

#[cfg(test)]
mod tests {
    /// The counts are read, and a sleep (the thread blocks) adds a voluntary switch.
    #[test]
    fn context_switches_are_read_and_a_sleep_counts_as_voluntary() -> Result<(), String> {
        let read = || super::context_switches().ok_or("/proc/thread-self/status has no switch counts");
        let before = read()?;
        std::thread::sleep(std::time::Duration::from_millis(5));
        let after = read()?;
        assert!(after.0 > before.0, "voluntary switches {} then {}", before.0, after.0);
        assert!(after.1 >= before.1);
        Ok(())
    }
}
