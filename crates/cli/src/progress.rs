//! Lines for the user beside the progress bars of the trainings (EDF and SE(3)-DiF alike).

use std::path::Path;
use std::time::Instant;

use indicatif::MultiProgress;

/// A line for the user: above the progress bars when they are drawn, else on stderr.
pub(crate) fn say(multi: &MultiProgress, line: String) {
    if multi.is_hidden() || multi.println(&line).is_err() {
        eprintln!("{line}");
    }
}

/// The closing line of one model's training: its steps, the wall time of this session, the
/// mean of the last (up to) 50 losses and where its loss plot is.
pub(crate) fn say_trained(
    multi: &MultiProgress,
    name: &str,
    steps: u64,
    started: Instant,
    losses: &[f64],
    dir: &Path,
) {
    let recent = &losses[losses.len().saturating_sub(50)..];
    let mean = recent.iter().sum::<f64>() / recent.len().max(1) as f64;
    say(
        multi,
        format!(
            "{name}: {steps} steps in {:.1} min (this session), mean loss of the last {} steps \
             {mean:.4}; {}",
            started.elapsed().as_secs_f64() / 60.0,
            recent.len(),
            dir.join("loss.png").display()
        ),
    );
}
