//! Progress bars: shown on a terminal, silent otherwise.

use std::io::IsTerminal;

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A bar of `len` steps; hidden unless `enabled` and stderr is a terminal.
pub fn bar(len: u64, prefix: &str, enabled: bool) -> ProgressBar {
    bar_in(None, len, prefix, enabled)
}

/// [`bar`], drawn among the bars of `multi` when given (cells training side by side, each
/// with its own line).
pub fn bar_in(multi: Option<&MultiProgress>, len: u64, prefix: &str, enabled: bool) -> ProgressBar {
    let bar = ProgressBar::new(len);
    if !enabled || !std::io::stderr().is_terminal() {
        bar.set_draw_target(ProgressDrawTarget::hidden());
        return bar;
    }
    let style = ProgressStyle::with_template(
        "{prefix:>12} [{elapsed_precise}] {wide_bar} {pos}/{len} test points  {msg}  (eta {eta})",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar());
    bar.set_style(style);
    bar.set_prefix(prefix.to_string());
    match multi {
        Some(m) => m.add(bar),
        None => bar,
    }
}
