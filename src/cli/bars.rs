//! Terminal progress bars: the binary's [`Observer`], drawn with indicatif on stderr (one
//! bar per [`Phase`], several at once for the tiler's passes), hidden off a terminal or
//! under `--quiet`. Warnings print above the bars.

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};
use patchdict::progress::{Observer, Phase};
use std::collections::HashMap;
use std::io::IsTerminal;
use std::sync::Mutex;

/// The bars of one command.
pub(crate) struct Bars {
    multi: MultiProgress,
    visible: bool,
    info: bool,
    bars: Mutex<HashMap<Phase, ProgressBar>>,
}

impl Bars {
    /// Bars on stderr, unless `quiet` or stderr is not a terminal.
    pub(crate) fn new(quiet: bool) -> Self {
        let visible = !quiet && std::io::stderr().is_terminal();
        Bars {
            multi: MultiProgress::with_draw_target(if visible {
                ProgressDrawTarget::stderr()
            } else {
                ProgressDrawTarget::hidden()
            }),
            visible,
            info: false,
            bars: Mutex::new(HashMap::new()),
        }
    }

    /// Also print [`Observer::info`] lines (the stages `patchdict run` starts).
    pub(crate) fn with_info(mut self, info: bool) -> Self {
        self.info = info;
        self
    }

    /// Removes every bar from the terminal (before a summary is printed).
    pub(crate) fn clear(&self) {
        for bar in self.lock().values() {
            bar.finish_and_clear();
        }
        let _ = self.multi.clear();
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<Phase, ProgressBar>> {
        self.bars.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn with(&self, phase: Phase, f: impl FnOnce(&ProgressBar)) {
        if !self.visible {
            return;
        }
        let mut bars = self.lock();
        let bar = bars
            .entry(phase)
            .or_insert_with(|| self.multi.add(styled(phase)));
        f(bar);
    }
}

fn styled(phase: Phase) -> ProgressBar {
    let bar = ProgressBar::new(0);
    let unit = phase.unit();
    let template =
        format!("{{msg}} [{{bar:30}}] {{human_pos}}/{{human_len}} {unit}, {{rate}}, ETA {{eta}}");
    if let Ok(style) = ProgressStyle::with_template(&template) {
        let points = unit == "points";
        bar.set_style(
            style
                .with_key(
                    "rate",
                    move |s: &ProgressState, w: &mut dyn std::fmt::Write| {
                        let _ = if points {
                            write!(w, "{:.1} M pts/s", s.per_sec() / 1e6)
                        } else {
                            write!(w, "{:.0}/s", s.per_sec())
                        };
                    },
                )
                .progress_chars("=> "),
        );
    }
    bar.set_message(phase.label());
    bar
}

impl Observer for Bars {
    fn begin(&self, phase: Phase, total: u64) {
        self.with(phase, |b| {
            if b.length() != Some(total) {
                b.set_length(total);
                b.reset_eta();
            }
        });
    }

    fn advance(&self, phase: Phase, n: u64) {
        self.with(phase, |b| b.inc(n));
    }

    fn position(&self, phase: Phase, done: u64) {
        self.with(phase, |b| b.set_position(done));
    }

    fn status(&self, phase: Phase, text: &str) {
        self.with(phase, |b| {
            b.set_message(format!("{} {text}", phase.label()))
        });
    }

    fn end(&self, phase: Phase) {
        self.with(phase, |b| b.finish());
    }

    fn info(&self, message: &str) {
        if !self.info {
        } else if self.visible {
            let _ = self.multi.println(message);
        } else {
            eprintln!("{message}");
        }
    }

    fn warn(&self, message: &str) {
        if self.visible {
            let _ = self.multi.println(format!("warning: {message}"));
        } else {
            eprintln!("warning: {message}");
        }
    }
}
