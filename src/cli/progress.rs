//! Progress bars and the log backend: everything goes to stderr; bars are hidden with
//! `--quiet` or when stderr is not a terminal; log lines suspend the bar while printing.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::sync::Mutex;

static BAR: Mutex<Option<ProgressBar>> = Mutex::new(None);
static LOGGER: Logger = Logger;

struct Logger;

impl log::Log for Logger {
    fn enabled(&self, m: &log::Metadata) -> bool {
        m.level() <= log::max_level()
    }
    fn log(&self, r: &log::Record) {
        if !self.enabled(r.metadata()) || !r.target().starts_with("iterfx") {
            return;
        }
        let line = match r.level() {
            log::Level::Error => format!("error: {}", r.args()),
            log::Level::Warn => format!("warning: {}", r.args()),
            _ => format!("{}", r.args()),
        };
        let bar = BAR.lock().ok().and_then(|b| b.clone());
        match bar {
            Some(b) => b.suspend(|| eprintln!("{line}")),
            None => eprintln!("{line}"),
        }
    }
    fn flush(&self) {}
}

/// Install the logger: warnings always, info unless quiet, debug with `-v`.
pub fn init_logging(quiet: bool, verbose: u8) {
    let _ = log::set_logger(&LOGGER);
    log::set_max_level(match (quiet, verbose) {
        (true, _) => log::LevelFilter::Warn,
        (false, 0) => log::LevelFilter::Info,
        (false, _) => log::LevelFilter::Debug,
    });
}

fn quiet() -> bool {
    log::max_level() < log::LevelFilter::Info
}

/// A bar over `n` frames (hidden when quiet or stderr is not a terminal).
pub fn frame_bar(n: u64, what: &str) -> ProgressBar {
    let bar = if quiet() || !std::io::stderr().is_terminal() {
        ProgressBar::with_draw_target(Some(n), ProgressDrawTarget::hidden())
    } else {
        ProgressBar::new(n)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} frames {msg} ({elapsed}, eta {eta})",
        )
        .expect("static template")
        .progress_chars("=> "),
    );
    bar.set_prefix(what.to_string());
    if let Ok(mut b) = BAR.lock() {
        *b = Some(bar.clone());
    }
    bar
}

/// Finish and unregister the bar.
pub fn finish(bar: &ProgressBar) {
    bar.finish_and_clear();
    if let Ok(mut b) = BAR.lock() {
        *b = None;
    }
}

/// The CLI's progress bar as the pipeline's progress.
pub struct Bar(std::cell::RefCell<Option<indicatif::ProgressBar>>);

impl Bar {
    pub fn new() -> Self {
        Bar(std::cell::RefCell::new(None))
    }
}

impl Default for Bar {
    fn default() -> Self {
        Self::new()
    }
}

impl crate::pipeline::Progress for Bar {
    fn start(&self, frames: u64, what: &str) {
        *self.0.borrow_mut() = Some(frame_bar(frames, what));
    }
    fn frame_done(&self) {
        if let Some(b) = &*self.0.borrow() {
            b.inc(1);
        }
    }
    fn finish(&self) {
        if let Some(b) = self.0.borrow_mut().take() {
            finish(&b);
        }
    }
}
