//! Memory accounting: the process's resident set size (Linux `/proc`), and
//! per-stage peaks from a background sampler.
//!
//! The kernel keeps one high-water mark per process (`VmHWM`); resetting it
//! (`/proc/self/clear_refs`) would also lose the peak a parent reads with
//! `wait4`, so per-stage peaks come from sampling `VmRSS` instead: a thread
//! reads it every [`SAMPLE_INTERVAL`] and keeps the largest value since the
//! last [`take_stage_peak`]. A stage during which the high-water mark rose
//! reached that mark, so its figure is exact; in the other stages a peak
//! shorter than the interval can be missed, never by [`peak_rss`].
//!
//! **Budget.** [`set_limit`] gives the run a memory budget: the sampler calls
//! the handler set with [`on_over_limit`] as soon as the resident set
//! exceeds it (the binary stops the run there), and the structures whose size
//! is a choice (the DF block cache, [`budget_share`]) are sized from it.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};
use std::sync::Mutex;
use std::time::Duration;

/// How often the sampler reads the resident set size.
pub const SAMPLE_INTERVAL: Duration = Duration::from_millis(20);

static STAGE_PEAK: AtomicU64 = AtomicU64::new(0);
/// The high-water mark at the previous [`take_stage_peak`].
static STAGE_HWM: AtomicU64 = AtomicU64::new(0);
static SAMPLER: AtomicBool = AtomicBool::new(false);
/// The budget in bytes; 0 for none.
static LIMIT: AtomicU64 = AtomicU64::new(0);
/// What the sampler calls, once, when the resident set exceeds [`LIMIT`].
static OVER_LIMIT: Mutex<Option<fn(OverLimit)>> = Mutex::new(None);
/// The stage running now, for [`OverLimit::stage`].
static STAGE: Mutex<&'static str> = Mutex::new("setup");

/// What [`on_over_limit`]'s handler is told.
#[derive(Clone, Copy, Debug)]
pub struct OverLimit {
    /// The budget, bytes.
    pub limit: u64,
    /// The resident set size that exceeded it, bytes.
    pub resident: u64,
    /// The stage that was running ([`set_stage`]).
    pub stage: &'static str,
}

/// Sets the memory budget (bytes; 0 for none).
pub fn set_limit(bytes: u64) {
    LIMIT.store(bytes, Relaxed);
}

/// The memory budget in bytes, if one is set.
pub fn limit() -> Option<u64> {
    Some(LIMIT.load(Relaxed)).filter(|&l| l > 0)
}

/// `1 / divisor` of the budget, for a structure whose size is a choice
/// (`None` without a budget).
pub fn budget_share(divisor: u64) -> Option<u64> {
    limit().map(|l| l / divisor.max(1))
}

/// Sets the handler the sampler calls (once, from its own thread) when the
/// resident set exceeds the budget. The handler should not return: the
/// binary's removes its temporary files and exits.
pub fn on_over_limit(handler: fn(OverLimit)) {
    *OVER_LIMIT.lock().unwrap_or_else(|e| e.into_inner()) = Some(handler);
}

/// Names the stage running now (for the over-limit report).
pub fn set_stage(name: &'static str) {
    *STAGE.lock().unwrap_or_else(|e| e.into_inner()) = name;
}

/// Peak resident set size of this process in bytes (`VmHWM`), if known.
pub fn peak_rss() -> Option<u64> {
    status_kib("VmHWM:").map(|k| k * 1024)
}

/// Current resident set size in bytes (`VmRSS`), if known.
pub fn current_rss() -> Option<u64> {
    status_kib("VmRSS:").map(|k| k * 1024)
}

fn status_kib(field: &str) -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with(field))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// Starts the stage sampler (once per process; later calls do nothing).
/// Without it [`take_stage_peak`] reports the current size only.
pub fn start_sampler() {
    if SAMPLER.swap(true, Relaxed) || current_rss().is_none() {
        return;
    }
    std::thread::Builder::new()
        .name("medzone-rss".into())
        .spawn(|| loop {
            if let Some(r) = current_rss() {
                STAGE_PEAK.fetch_max(r, Relaxed);
                if let Some(limit) = limit().filter(|&l| r > l) {
                    let handler = OVER_LIMIT.lock().unwrap_or_else(|e| e.into_inner()).take();
                    if let Some(h) = handler {
                        let stage = *STAGE.lock().unwrap_or_else(|e| e.into_inner());
                        h(OverLimit { limit, resident: r, stage });
                    }
                }
            }
            std::thread::sleep(SAMPLE_INTERVAL);
        })
        .map(|_| ())
        .unwrap_or_else(|_| SAMPLER.store(false, Relaxed));
}

/// Hands memory the allocator holds free back to the operating system
/// (glibc's `malloc_trim`; elsewhere a no-op). Called when a stage drops a
/// large structure: glibc keeps small freed blocks in its arenas, so
/// without it the resident set would not shrink.
pub fn release_free() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only returns unused pages of the allocator's own
    // arenas; it takes no pointers and is safe to call at any time.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// The largest resident set size since the previous call (or since the
/// sampler started), including the size now; resets the stage peak. It is
/// the sampled largest, or the high-water mark where that rose since the
/// previous call: the process's largest size was then reached in between.
pub fn take_stage_peak() -> u64 {
    let now = current_rss().unwrap_or(0);
    let sampled = STAGE_PEAK.swap(0, Relaxed).max(now);
    let hwm = peak_rss().unwrap_or(0);
    stage_figure(sampled, STAGE_HWM.swap(hwm, Relaxed), hwm)
}

/// A stage's peak from its sampled largest size and the high-water mark
/// before and after it (0 before: not known).
fn stage_figure(sampled: u64, hwm_before: u64, hwm_after: u64) -> u64 {
    if hwm_before > 0 && hwm_after > hwm_before {
        sampled.max(hwm_after)
    } else {
        sampled
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rise_of_the_high_water_mark_is_the_stage_peak() {
        // The mark rose during the stage: the stage reached it, however
        // briefly, whatever the sampler saw.
        assert_eq!(stage_figure(100, 300, 500), 500);
        // It did not rise: the peak of an earlier stage, not this one's.
        assert_eq!(stage_figure(100, 500, 500), 100);
        // No mark before (the first stage figure): only the samples.
        assert_eq!(stage_figure(100, 0, 500), 100);
        assert_eq!(stage_figure(700, 300, 500), 700);
    }

    #[test]
    fn stage_peak_sees_an_allocation() {
        start_sampler();
        take_stage_peak();
        let before = current_rss().unwrap();
        let big = vec![1u8; 64 << 20];
        std::hint::black_box(&big);
        std::thread::sleep(SAMPLE_INTERVAL * 5);
        drop(big);
        assert!(take_stage_peak() >= before + (60 << 20), "the sampler missed a 64 MiB block");
    }
}
