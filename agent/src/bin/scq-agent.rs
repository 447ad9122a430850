//! `scq-agent --config FILE`: one predator's agent process (started by `scq launch`).

fn main() -> std::process::ExitCode {
    protocol::process::main_with_config(agent::process::run)
}
