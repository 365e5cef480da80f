//! The progress bar of every long job: training loops, the latent cache, demonstration
//! generation, closed-loop trials, replays. One style, on stderr (indicatif hides it when stderr
//! is not a terminal), so the commands look and read alike.
//!
//! ```
//! let bar = progress::bar(false, 10, "trials"); // hidden: a quiet run or a test
//! bar.inc(1);
//! assert_eq!(bar.position(), 1);
//! bar.finish_and_clear();
//! ```

pub use indicatif::ProgressBar;
use indicatif::ProgressStyle;

/// A bar of `len` steps labelled `what` (hidden when `show` is false): the label, the bar, the
/// count, the elapsed time, the estimate, then the job's message.
pub fn bar(show: bool, len: u64, what: &str) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    let style = ProgressStyle::with_template("{prefix:>16} [{bar:30}] {pos}/{len} {elapsed_precise} (eta {eta}) {msg}")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
    bar.set_style(style);
    bar.set_prefix(what.to_string());
    bar
}
