//! Training progress as a person watching `train` or a benchmark sees it.
use mrd::train::Progress;
use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// Training progress on stderr: one rewritten line on a terminal, a line every 50
/// evaluations otherwise (logs and CI output stay readable).
pub struct ProgressLine {
    tty: bool,
    last: Option<Instant>,
}

impl ProgressLine {
    pub fn new() -> Self {
        Self {
            tty: std::io::stderr().is_terminal(),
            last: None,
        }
    }

    pub fn update(&mut self, p: &Progress) {
        let text = format!(
            "phase {}/{} {:<12} evaluation {:>4}/{:<4} bound {:.3}",
            p.phase + 1,
            p.phases,
            p.phase_name,
            p.evaluation,
            p.max_evaluations,
            p.bound
        );
        let mut err = std::io::stderr().lock();
        if self.tty {
            if self
                .last
                .is_none_or(|t| t.elapsed() > Duration::from_millis(100))
            {
                let _ = write!(err, "\r\x1b[2K{text}");
                let _ = err.flush();
                self.last = Some(Instant::now());
            }
        } else if p.evaluation == 1 || p.evaluation.is_multiple_of(50) {
            let _ = writeln!(err, "{text}");
        }
    }

    pub fn finish(&self) {
        if self.tty {
            eprintln!();
        }
    }
}

impl Default for ProgressLine {
    fn default() -> Self {
        Self::new()
    }
}
