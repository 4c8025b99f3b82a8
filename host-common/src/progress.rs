//! Progress that shows wherever the output goes. On a terminal: indicatif's bars. Elsewhere (a
//! log file, CI, `nohup`), where those bars draw nothing: the same figures as a plain line on
//! stderr every [`PLAIN_INTERVAL`], so a running job can be told from a hung one.

use std::io::{IsTerminal, Write};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle, TermLike};

/// How often a plain progress line is printed off a terminal.
pub const PLAIN_INTERVAL: Duration = Duration::from_secs(30);

/// A progress bar over `len` items named `what` (`steps`, `episodes`), indented by `indent`;
/// `{msg}` shows what the caller sets with `set_message`.
pub fn bar(len: usize, what: &str, indent: &str) -> ProgressBar {
    let (target, template) = if std::io::stderr().is_terminal() {
        (
            ProgressDrawTarget::stderr(),
            format!("{indent}{{bar:30}} {{pos}}/{{len}} {what}  {{msg}}  [{{elapsed}} < {{eta}}]"),
        )
    } else {
        (
            ProgressDrawTarget::term_like_with_hz(Box::new(PlainLines::default()), 1),
            format!(
                "{indent}{{pos}}/{{len}} {what} ({{percent}}%)  {{msg}}  [{{elapsed}} elapsed, \
                 {{eta}} left]"
            ),
        )
    };
    let b = ProgressBar::with_draw_target(Some(len as u64), target);
    b.set_style(
        ProgressStyle::with_template(&template).unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    b
}

/// A "terminal" that prints a bar's line as a plain line, at most once per [`PLAIN_INTERVAL`],
/// and ignores cursor movement.
#[derive(Debug, Default)]
struct PlainLines {
    last: Mutex<Option<Instant>>,
}

impl TermLike for PlainLines {
    fn width(&self) -> u16 {
        120
    }
    fn move_cursor_up(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_down(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_right(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_left(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn write_line(&self, s: &str) -> std::io::Result<()> {
        if s.trim().is_empty() {
            return Ok(());
        }
        let mut last = self.last.lock().unwrap_or_else(|e| e.into_inner());
        let now = Instant::now();
        if last.is_some_and(|t| now.duration_since(t) < PLAIN_INTERVAL) {
            return Ok(());
        }
        *last = Some(now);
        writeln!(std::io::stderr(), "{}", s.trim_end())
    }
    fn write_str(&self, s: &str) -> std::io::Result<()> {
        self.write_line(s)
    }
    fn clear_line(&self) -> std::io::Result<()> {
        Ok(())
    }
    fn flush(&self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}
