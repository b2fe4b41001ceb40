//! The process's malloc settings for evaluation runs (glibc on Linux; elsewhere nothing).
//!
//! glibc serves a block of 128 KiB or more with a fresh `mmap` (its threshold adapts upward
//! only after such a block is freed) and gives free memory at the top of an arena back to the
//! kernel beyond 128 KiB. A step allocates a few buffers per view of a few hundred kilobytes to
//! a few megabytes (the VLM-sized image and its copies, map layers, grids); from fresh pages,
//! each costs its first-touch page faults again (about a millisecond per megabyte on the
//! development machine: a sixth of a concurrent run's first second, by `perf`). With
//! `runtime.malloc_mmap_threshold_mb` and `runtime.malloc_trim_threshold_mb` such blocks come
//! from the arenas and freed pages are kept for the next view. The peak memory is the same;
//! the process keeps it until it exits instead of handing it back between steps.

use scope_core::config::RuntimeConfig;

/// Applies the malloc settings of `cfg` to the whole process (idempotent; a setting of 0
/// leaves glibc's own). Returns whether every setting took (glibc refuses a value out of its
/// range; non-glibc targets have nothing to set and return `true`).
pub fn tune_malloc(cfg: &RuntimeConfig) -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const MIB: i64 = 1 << 20;
        let settings = [
            (libc::M_MMAP_THRESHOLD, cfg.malloc_mmap_threshold_mb),
            (libc::M_TRIM_THRESHOLD, cfg.malloc_trim_threshold_mb),
        ];
        let mut all = true;
        for (param, mb) in settings {
            if mb == 0 {
                continue;
            }
            let Ok(bytes) = libc::c_int::try_from(i64::from(mb) * MIB) else {
                all = false;
                continue;
            };
            // SAFETY: `mallopt` only changes allocator parameters (under glibc's own lock); an
            // unaccepted value is reported by its return value, not undefined.
            all &= unsafe { libc::mallopt(param, bytes) } == 1;
        }
        all
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        let _ = cfg;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_settings_take() {
        assert!(tune_malloc(&RuntimeConfig::default()));
    }
}
