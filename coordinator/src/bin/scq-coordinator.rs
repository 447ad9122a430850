//! `scq-coordinator --config FILE`: the coordinator process (started by `scq launch`).

fn main() {
    std::process::exit(match protocol::process::main_with_config(coordinator::process::run) {
        Ok(()) => 0,
        Err(()) => 1,
    })
}
