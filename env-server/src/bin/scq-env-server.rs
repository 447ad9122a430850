//! `scq-env-server --config FILE`: the env-server process (started by `scq launch`).

fn main() -> std::process::ExitCode {
    protocol::process::main_with_config(env_server::process::run)
}
