//! `scq-agent --config FILE`: one predator's agent process (started by `scq launch`).

fn main() {
    std::process::exit(match protocol::process::main_with_config(agent::process::run) {
        Ok(()) => 0,
        Err(()) => 1,
    })
}
