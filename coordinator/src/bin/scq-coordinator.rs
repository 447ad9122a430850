//! `scq-coordinator --config FILE`: the coordinator process (started by `scq launch`).

fn main() -> std::process::ExitCode {
    protocol::process::main_with_config(coordinator::process::run)
}
