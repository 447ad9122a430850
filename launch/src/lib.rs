//! The scq launcher library.
