//! The predator-prey world and the env-server state machine.
