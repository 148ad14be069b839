//! What the verbs share: the progress bar, the logger, SIGINT/SIGTERM onto
//! the study's stop flag, and the mapping of errors onto exit codes.

use ductmix_study::{ProgressSink, StudyError};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Instant;

/// Errors of the command line are the study's errors (with their codes).
pub type CliError = StudyError;

pub use ductmix_study::load_resolved;

static STOP: OnceLock<Arc<AtomicBool>> = OnceLock::new();

/// The stop flag: raised by SIGINT or SIGTERM, polled by every study phase.
pub fn stop_flag() -> &'static AtomicBool {
    STOP.get_or_init(|| Arc::new(AtomicBool::new(false)))
}

/// Put SIGINT and SIGTERM onto the stop flag, for the verbs whose phases
/// poll it (before their first phase, so no phase runs unguarded). A second
/// signal while the flag is up ends the process at once (the default
/// action), so a stop that takes too long can still be forced.
pub fn install_signal_handlers() {
    let flag = STOP.get_or_init(|| Arc::new(AtomicBool::new(false)));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register_conditional_default(sig, Arc::clone(flag));
        let _ = signal_hook::flag::register(sig, Arc::clone(flag));
    }
}

/// Progress: a bar redrawn in place when stderr is a terminal, plain log lines
/// (at most every 5 s) otherwise (CI, job arrays, redirected output); both
/// with the rate (units of the phase per second), the elapsed time and the
/// time left at that rate. A new phase starts its own clock.
pub struct Progress {
    state: Mutex<ProgressState>,
    tty: bool,
    /// Draw anything at all (`-q` turns progress off).
    on: bool,
}

struct ProgressState {
    /// Last line drawn.
    drawn: Instant,
    phase: String,
    /// When the phase started and how far it was then (a resumed run
    /// starts part of the way through).
    since: Instant,
    done0: u64,
}

impl Progress {
    pub fn new(on: bool) -> Self {
        use std::io::IsTerminal;
        let now = Instant::now();
        Self {
            state: Mutex::new(ProgressState {
                drawn: now,
                phase: String::new(),
                since: now,
                done0: 0,
            }),
            tty: std::io::stderr().is_terminal(),
            on,
        }
    }
}

/// Seconds as h:mm:ss (or m:ss below an hour).
pub fn clock(s: f64) -> String {
    if !s.is_finite() {
        return "--:--".into();
    }
    let s = s.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
    } else {
        format!("{}:{:02}", s / 60, s % 60)
    }
}

/// The progress line of `done` of `total` after `elapsed` seconds of a
/// phase that started at `done0`.
pub fn progress_line(label: &str, done: u64, total: u64, done0: u64, elapsed: f64) -> String {
    let frac = done as f64 / total.max(1) as f64;
    let rate = if elapsed > 0.0 {
        done.saturating_sub(done0) as f64 / elapsed
    } else {
        f64::NAN
    };
    let left = if rate > 0.0 {
        total.saturating_sub(done) as f64 / rate
    } else {
        f64::NAN
    };
    let n = ((frac * 30.0) as usize).min(30);
    format!(
        "{label} [{}{}] {:5.1} % {done}/{total}, {} /s, elapsed {}, left {}",
        "#".repeat(n),
        " ".repeat(30 - n),
        100.0 * frac,
        if rate.is_finite() {
            format!("{rate:.3e}")
        } else {
            "--".into()
        },
        clock(elapsed),
        clock(left)
    )
}

impl ProgressSink for Progress {
    fn tick(&self, label: &str, done: u64, total: u64) {
        if !self.on {
            return;
        }
        let Ok(mut st) = self.state.lock() else {
            return;
        };
        if st.phase != label {
            if self.tty && !st.phase.is_empty() {
                eprintln!();
            }
            st.phase = label.to_string();
            st.since = Instant::now();
            st.done0 = done;
        }
        let elapsed = st.since.elapsed().as_secs_f64();
        if self.tty {
            if st.drawn.elapsed().as_secs_f64() > 0.2 || done == total {
                st.drawn = Instant::now();
                eprint!(
                    "\r{}\x1b[K",
                    progress_line(label, done, total, st.done0, elapsed)
                );
                if done == total {
                    eprintln!();
                    st.phase.clear();
                }
            }
        } else if st.drawn.elapsed().as_secs_f64() > 5.0 {
            st.drawn = Instant::now();
            eprintln!("{}", progress_line(label, done, total, st.done0, elapsed));
        }
    }
}

/// The library's log lines (cases skipped, phases, warnings) on stderr.
struct StderrLog;

impl log::Log for StderrLog {
    fn enabled(&self, m: &log::Metadata) -> bool {
        m.level() <= log::max_level()
    }
    fn log(&self, r: &log::Record) {
        if self.enabled(r.metadata()) {
            eprintln!("{}", r.args());
        }
    }
    fn flush(&self) {}
}

static LOGGER: StderrLog = StderrLog;

/// Send the library's log records up to `level` to stderr.
pub fn install_logger(level: log::LevelFilter) {
    if log::set_logger(&LOGGER).is_ok() {
        log::set_max_level(level);
    }
}
