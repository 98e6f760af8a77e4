//! A plain-text progress bar with rate and ETA on stderr (no dependency): redrawn in place with
//! `\r` at most a few times a second, and finished with a newline.

use std::io::Write;
use std::time::{Duration, Instant};

/// Progress of `total` units of work.
#[derive(Debug)]
pub struct Progress {
    label: String,
    total: u64,
    done: u64,
    start: Instant,
    last_draw: Option<Instant>,
    enabled: bool,
}

const REDRAW: Duration = Duration::from_millis(250);
const WIDTH: usize = 30;

/// `1h02m03s`, `4m05s` or `6s`.
pub fn format_duration(secs: f64) -> String {
    if !secs.is_finite() {
        return "?".into();
    }
    let s = secs.round() as u64;
    match (s / 3600, (s / 60) % 60, s % 60) {
        (0, 0, sec) => format!("{sec}s"),
        (0, m, sec) => format!("{m}m{sec:02}s"),
        (h, m, sec) => format!("{h}h{m:02}m{sec:02}s"),
    }
}

impl Progress {
    /// `enabled = false` draws nothing (tests, `--quiet`).
    pub fn new(label: &str, total: u64, enabled: bool) -> Self {
        Self { label: label.to_string(), total, done: 0, start: Instant::now(), last_draw: None, enabled }
    }

    pub fn elapsed(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Units per second so far.
    pub fn rate(&self) -> f64 {
        let t = self.elapsed();
        if t > 0.0 { self.done as f64 / t } else { 0.0 }
    }

    /// Adds `n` finished units and redraws when due (always at the end).
    pub fn advance(&mut self, n: u64) {
        self.done = (self.done + n).min(self.total);
        let due = self.last_draw.is_none_or(|t| t.elapsed() >= REDRAW) || self.done == self.total;
        if self.enabled && due {
            self.last_draw = Some(Instant::now());
            let line = self.line();
            let mut err = std::io::stderr().lock();
            let _ = write!(err, "\r{line}");
            if self.done == self.total {
                let _ = writeln!(err);
            }
            let _ = err.flush();
        }
    }

    /// The bar as text, e.g. `render [#####-----] 50/100 12.3/s ETA 4s`.
    pub fn line(&self) -> String {
        let frac = if self.total > 0 { self.done as f64 / self.total as f64 } else { 1.0 };
        let filled = ((frac * WIDTH as f64).round() as usize).min(WIDTH);
        let rate = self.rate();
        let eta = if rate > 0.0 { (self.total - self.done) as f64 / rate } else { f64::INFINITY };
        let tail = if self.done == self.total {
            format!("in {}", format_duration(self.elapsed()))
        } else {
            format!("ETA {}", format_duration(eta))
        };
        format!(
            "{} [{}{}] {}/{} {:.1}/s {}",
            self.label,
            "#".repeat(filled),
            "-".repeat(WIDTH - filled),
            self.done,
            self.total,
            rate,
            tail
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats() {
        assert_eq!(format_duration(5.4), "5s");
        assert_eq!(format_duration(65.0), "1m05s");
        assert_eq!(format_duration(3725.0), "1h02m05s");
        let mut p = Progress::new("render", 4, false);
        p.advance(2);
        assert!(p.line().starts_with("render [###############---------------] 2/4"), "{}", p.line());
        p.advance(5);
        assert!(p.line().contains("4/4") && p.line().contains(" in "));
    }
}
