//! Progress a person at a terminal sees: training per phase with its bound, a session's
//! trajectory, a replay's graph time. Drawn on stderr only when it is a terminal, so logs and
//! CI output stay as they are; what a log needs is logged by the code that does the work.
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use mrd::train::Progress;
use msg::TrajectoryPhase;
use std::io::IsTerminal;

const TRAINING: &str = "{prefix} [{bar:30}] {pos:>4}/{len:<4} {msg}";
const SESSION: &str = "{prefix:<9} [{bar:30}] {percent:>3}%  {msg}";
const REPLAY: &str = "replay [{bar:30}] {percent:>3}%  {msg}";

/// A bar on stderr, drawn at most 10 times a second, with `template`; hidden (it costs
/// nothing) when stderr is not a terminal.
fn bar(len: u64, template: &str) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr_with_hz(10));
    // The templates are constants of this file: a bad one is a bug caught by its tests.
    if let Ok(style) = ProgressStyle::with_template(template) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

/// Training: one bar per phase, its evaluations against the phase's budget, and the bound.
#[derive(Default)]
pub struct ProgressLine {
    /// The phase the bar shows, and the bar.
    current: Option<(usize, ProgressBar)>,
}

impl ProgressLine {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn update(&mut self, p: &Progress) {
        if self
            .current
            .as_ref()
            .is_none_or(|(phase, _)| *phase != p.phase)
        {
            self.finish();
            let b = bar(p.max_evaluations as u64, TRAINING);
            b.set_prefix(format!(
                "phase {}/{} {:<12}",
                p.phase + 1,
                p.phases,
                p.phase_name
            ));
            self.current = Some((p.phase, b));
        }
        if let Some((_, b)) = &self.current {
            b.set_position(p.evaluation as u64);
            b.set_message(format!("bound {:.3}", p.bound));
        }
    }

    /// Leaves the last phase's bar as it ended.
    pub fn finish(&mut self) {
        if let Some((_, b)) = self.current.take() {
            b.abandon();
        }
    }
}

/// A session: the trajectory's phase and how far it has played.
pub struct SessionProgress(ProgressBar);

impl SessionProgress {
    pub fn new() -> Self {
        Self(bar(1000, SESSION))
    }

    /// Whether anything is drawn (stderr is a terminal): when not, asking the monitor for
    /// the trajectory 50 times a second is wasted.
    pub fn shown(&self) -> bool {
        !self.0.is_hidden()
    }

    /// `trajectory`: the latent sampler's newest (phase, progress in 0..=1), if any yet;
    /// `message`: what else to show.
    pub fn update(&self, trajectory: Option<(TrajectoryPhase, f64)>, message: String) {
        if let Some((phase, progress)) = trajectory {
            self.0.set_prefix(format!("{phase:?}").to_lowercase());
            self.0
                .set_position((progress.clamp(0.0, 1.0) * 1000.0) as u64);
        }
        self.0.set_message(message);
    }

    pub fn finish(&self) {
        self.0.finish_and_clear();
    }
}

impl Default for SessionProgress {
    fn default() -> Self {
        Self::new()
    }
}

/// A replay: graph time replayed of the recording's, and the speed against real time.
pub struct ReplayProgress(ProgressBar);

impl ReplayProgress {
    pub fn new(total_s: f64) -> Self {
        Self(bar((total_s * 10.0).ceil() as u64, REPLAY))
    }

    pub fn update(&self, done_s: f64, wall_s: f64) {
        self.0.set_position((done_s * 10.0) as u64);
        self.0.set_message(format!(
            "{done_s:.1} s of graph time ({:.0}x real time)",
            done_s / wall_s.max(1e-9)
        ));
    }

    pub fn finish(&self) {
        self.0.finish_and_clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every template parses (a bad one would silently fall back to indicatif's default).
    #[test]
    fn the_templates_parse() {
        for t in [TRAINING, SESSION, REPLAY] {
            assert!(ProgressStyle::with_template(t).is_ok(), "{t}");
        }
    }
}
