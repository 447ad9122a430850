//! `scq-env-server --config FILE`: the env-server process (started by `scq launch`).

fn main() {
    std::process::exit(match protocol::process::main_with_config(env_server::process::run) {
        Ok(()) => 0,
        Err(()) => 1,
    })
}
