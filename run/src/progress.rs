//! Progress of the long-running tools (`learner simulate`, `learner eval`, `learner paper`).
//!
//! On a terminal (standard error is a TTY) a [`Progress`] is an indicatif bar on standard error,
//! cleared when it finishes. Anywhere else (a pipe, a log file, a test) it writes plain,
//! rate-limited lines instead, so logs stay readable: one when it starts, one each time another
//! tenth of the work is done or [`PLAIN_EVERY`] has passed since the last line, whichever comes
//! first, and one at the end. A line reads
//!
//! ```text
//! eval: 12/40 episodes (30%, 1.2 s, eta 2.8 s) rule
//! ```
//!
//! with no escape codes and no carriage returns. Progress never writes to standard output, so
//! results printed there (summaries, tables) stay intact.

use std::fmt::Write as _;
use std::io::Write;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Longest time between two plain lines while work is being done.
pub const PLAIN_EVERY: Duration = Duration::from_secs(10);

/// A progress bar on a terminal, plain lines elsewhere, or nothing ([`Progress::hidden`]).
///
/// Shared between threads by reference (`&Progress` is `Send`): every method takes `&self`.
pub struct Progress {
    label: String,
    unit: String,
    total: u64,
    every: Duration,
    started: Instant,
    bar: Option<indicatif::ProgressBar>,
    state: Mutex<State>,
}

struct State {
    /// Units done so far (never more than `total`).
    done: u64,
    /// Where plain lines go (None: a bar, or hidden).
    out: Option<Box<dyn Write + Send>>,
    /// Tenths of the work done when the last line was written.
    tenths: u64,
    /// `done` when the last line was written, and when.
    printed: Option<u64>,
    last_line: Instant,
    /// The current message (what is being worked on).
    message: String,
}

impl Progress {
    /// `total` units of work called `label`, e.g. `Progress::new("eval", 96, "episodes")`: a bar
    /// when standard error is a terminal, plain lines on standard error otherwise.
    pub fn new(label: &str, total: u64, unit: &str) -> Progress {
        let target = indicatif::ProgressDrawTarget::stderr();
        if target.is_hidden() {
            return Progress::plain(label, total, unit, Box::new(std::io::stderr()), PLAIN_EVERY);
        }
        let bar = indicatif::ProgressBar::with_draw_target(Some(total), target);
        // `{{`/`}}` are literal braces in the template; the unit is ours, never user input.
        let template = format!(
            "{{prefix}} {{elapsed_precise}} [{{wide_bar:.cyan/blue}}] {{pos}}/{{len}} {}, eta {{eta}} {{msg}}",
            unit.replace(['{', '}'], "")
        );
        let style = indicatif::ProgressStyle::with_template(&template)
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
        bar.set_style(style.progress_chars("=> "));
        bar.set_prefix(label.to_string());
        Progress::with(label, total, unit, PLAIN_EVERY, Some(bar), None)
    }

    /// Plain lines to `out` (at least every `every` while work is done, and at each tenth).
    /// This is what [`Progress::new`] does when standard error is not a terminal; tests pass
    /// their own writer.
    pub fn plain(
        label: &str,
        total: u64,
        unit: &str,
        out: Box<dyn Write + Send>,
        every: Duration,
    ) -> Progress {
        let p = Progress::with(label, total, unit, every, None, Some(out));
        {
            let mut st = p.lock();
            p.write_progress(&mut st);
        }
        p
    }

    /// Reports nothing at all.
    pub fn hidden() -> Progress {
        Progress::with("", 0, "", PLAIN_EVERY, None, None)
    }

    fn with(
        label: &str,
        total: u64,
        unit: &str,
        every: Duration,
        bar: Option<indicatif::ProgressBar>,
        out: Option<Box<dyn Write + Send>>,
    ) -> Progress {
        let now = Instant::now();
        Progress {
            label: label.to_string(),
            unit: unit.to_string(),
            total,
            every,
            started: now,
            bar,
            state: Mutex::new(State {
                done: 0,
                out,
                tenths: 0,
                printed: None,
                last_line: now,
                message: String::new(),
            }),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The total number of units.
    pub fn total(&self) -> u64 {
        self.total
    }

    /// Units done so far.
    pub fn done(&self) -> u64 {
        self.lock().done
    }

    /// `n` more units done.
    pub fn inc(&self, n: u64) {
        if let Some(bar) = &self.bar {
            bar.inc(n);
        }
        let mut st = self.lock();
        st.done = st.done.saturating_add(n).min(self.total);
        if st.out.is_none() {
            return;
        }
        // No work at all counts as all of it done.
        let tenths = (st.done * 10).checked_div(self.total).unwrap_or(10);
        let finished = st.done == self.total && st.printed != Some(self.total);
        let due = st.printed != Some(st.done) && st.last_line.elapsed() >= self.every;
        if finished || tenths > st.tenths || due {
            st.tenths = tenths;
            self.write_progress(&mut st);
        }
    }

    /// What is being worked on now (a bar shows it after the counts; plain lines end with it).
    pub fn set_message(&self, msg: &str) {
        if let Some(bar) = &self.bar {
            bar.set_message(msg.to_string());
        }
        self.lock().message = msg.to_string();
    }

    /// Prints a line of its own: above the bar on a terminal, as a plain line otherwise.
    pub fn println(&self, msg: &str) {
        if let Some(bar) = &self.bar {
            bar.println(msg);
            return;
        }
        let mut st = self.lock();
        if let Some(out) = st.out.as_mut() {
            let _ = writeln!(out, "{msg}");
            let _ = out.flush();
        }
    }

    /// Ends the progress: clears the bar, or writes the last plain line if it is not out yet.
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
        let mut st = self.lock();
        if st.out.is_some() && st.printed != Some(st.done) {
            self.write_progress(&mut st);
        }
    }

    /// The plain line for the current state.
    fn line(&self, st: &State) -> String {
        let pct = (st.done * 100).checked_div(self.total).unwrap_or(100);
        let elapsed = self.started.elapsed().as_secs_f64();
        let mut s = format!(
            "{}: {}/{} {} ({pct}%, {}",
            self.label,
            st.done,
            self.total,
            self.unit,
            secs(elapsed)
        );
        if st.done > 0 && st.done < self.total {
            let eta = elapsed * (self.total - st.done) as f64 / st.done as f64;
            let _ = write!(s, ", eta {}", secs(eta));
        }
        s.push(')');
        if !st.message.is_empty() {
            s.push(' ');
            s.push_str(&st.message);
        }
        // Plain means plain: nothing that moves a cursor, whatever a message holds.
        s.retain(|c| !c.is_control());
        s
    }

    fn write_progress(&self, st: &mut State) {
        let line = self.line(st);
        if let Some(out) = st.out.as_mut() {
            let _ = writeln!(out, "{line}");
            let _ = out.flush();
        }
        st.printed = Some(st.done);
        st.last_line = Instant::now();
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        // A bar left behind by an early return (an error) must not stay on the screen.
        if let Some(bar) = &self.bar
            && !bar.is_finished()
        {
            bar.finish_and_clear();
        }
    }
}

/// `0.4 s`, `12.3 s`, `4m05s`, `2h03m`.
fn secs(s: f64) -> String {
    if !s.is_finite() || s < 0.0 {
        return "?".into();
    }
    if s < 60.0 {
        return format!("{s:.1} s");
    }
    let whole = s.round() as u64;
    if whole < 3600 {
        format!("{}m{:02}s", whole / 60, whole % 60)
    } else {
        format!("{}h{:02}m", whole / 3600, whole % 3600 / 60)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    /// A writer tests can read back.
    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);

    impl Write for Shared {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Shared {
        fn lines(&self) -> Vec<String> {
            String::from_utf8(self.0.lock().unwrap().clone())
                .unwrap()
                .lines()
                .map(String::from)
                .collect()
        }
    }

    fn counts(line: &str, label: &str) -> (u64, u64) {
        let rest = line
            .strip_prefix(&format!("{label}: "))
            .unwrap_or_else(|| panic!("{line}"));
        let frac = rest.split(' ').next().unwrap();
        let (a, b) = frac.split_once('/').unwrap();
        (a.parse().unwrap(), b.parse().unwrap())
    }

    #[test]
    fn plain_lines_every_tenth_and_at_the_end() {
        let out = Shared::default();
        let p = Progress::plain(
            "simulate",
            1000,
            "control steps",
            Box::new(out.clone()),
            Duration::from_secs(3600),
        );
        for _ in 0..1000 {
            p.inc(1);
        }
        p.finish();
        let lines = out.lines();
        // The start, each of the ten tenths (the last one is the end); finish adds nothing.
        assert_eq!(lines.len(), 11, "{lines:#?}");
        let got: Vec<(u64, u64)> = lines.iter().map(|l| counts(l, "simulate")).collect();
        let want: Vec<(u64, u64)> = (0..=10).map(|k| (k * 100, 1000)).collect();
        assert_eq!(got, want);
        assert!(lines[0].starts_with("simulate: 0/1000 control steps (0%, "));
        assert!(
            lines[5].contains("(50%, ") && lines[5].contains("eta "),
            "{}",
            lines[5]
        );
        assert!(lines[10].starts_with("simulate: 1000/1000 control steps (100%, "));
        assert!(!lines[10].contains("eta"), "{}", lines[10]);
        for l in &lines {
            assert!(!l.contains('\r') && !l.contains('\x1b'), "{l:?}");
        }
    }

    #[test]
    fn plain_lines_are_rate_limited_by_time_and_carry_the_message() {
        let out = Shared::default();
        let p = Progress::plain(
            "eval",
            1_000_000,
            "episodes",
            Box::new(out.clone()),
            Duration::ZERO,
        );
        // With `every` = 0 each new count is due; the same count is never printed twice.
        p.set_message("no-control\x1b[31m\r");
        p.inc(1);
        p.inc(0);
        p.finish();
        p.finish();
        let lines = out.lines();
        assert_eq!(lines.len(), 2, "{lines:#?}");
        assert_eq!(counts(&lines[1], "eval"), (1, 1_000_000));
        assert!(lines[1].ends_with(" no-control[31m"), "{}", lines[1]);
        assert!(!lines[1].contains('\x1b') && !lines[1].contains('\r'));

        // A long `every`: only tenths are printed, and finish writes the count reached.
        let out = Shared::default();
        let p = Progress::plain(
            "eval",
            100,
            "episodes",
            Box::new(out.clone()),
            Duration::from_secs(3600),
        );
        for _ in 0..25 {
            p.inc(1);
        }
        p.finish();
        let got: Vec<(u64, u64)> = out.lines().iter().map(|l| counts(l, "eval")).collect();
        assert_eq!(got, vec![(0, 100), (10, 100), (20, 100), (25, 100)]);
    }

    #[test]
    fn counts_saturate_and_println_goes_to_the_same_writer() {
        let out = Shared::default();
        let p = Progress::plain("paper", 4, "runs", Box::new(out.clone()), PLAIN_EVERY);
        p.println("learner paper: 4 runs");
        p.inc(3);
        p.inc(5);
        assert_eq!(p.done(), 4);
        p.finish();
        let lines = out.lines();
        assert_eq!(lines[1], "learner paper: 4 runs");
        assert_eq!(counts(lines.last().unwrap(), "paper"), (4, 4));
        assert_eq!(lines.iter().filter(|l| l.contains("4/4")).count(), 1);
    }

    #[test]
    fn empty_work_and_hidden_progress() {
        let out = Shared::default();
        let p = Progress::plain("x", 0, "steps", Box::new(out.clone()), PLAIN_EVERY);
        p.finish();
        assert_eq!(out.lines().len(), 1);
        assert!(out.lines()[0].starts_with("x: 0/0 steps (100%, "));
        let h = Progress::hidden();
        h.inc(10);
        h.println("nothing");
        h.finish();
        assert_eq!(h.done(), 0);
    }

    #[test]
    fn durations_read_well() {
        assert_eq!(secs(0.04), "0.0 s");
        assert_eq!(secs(12.34), "12.3 s");
        assert_eq!(secs(245.0), "4m05s");
        assert_eq!(secs(7380.0), "2h03m");
        assert_eq!(secs(f64::NAN), "?");
    }
}
