//! Background CPU work: bookkeeping no agent step is waiting on — the transcript of a call to
//! a backend that takes raw pixels (the in-process surrogate), a step view's images — runs on a
//! process-wide pool of threads at a lower scheduling priority ([`BACKGROUND_NICE`] on Linux),
//! so it takes the CPU the episodes' own work leaves instead of competing with it.
//!
//! Why: at the start of a concurrent run every episode renders and integrates its first views
//! at once, and the CPU is the limit; encoding the transcripts of the first calls on the
//! blocking pool beside that work (a quarter of the CPU then, by `perf`) delayed every
//! episode's first step. A job here still runs at once when a core is idle.
//!
//! A job's caller awaits its result as it would a `spawn_blocking` task's; a job that panics
//! gives its panic back to the caller ([`run`]).

use std::any::Any;
use std::sync::OnceLock;

/// How much lower than the episodes' threads the pool's threads run (a Linux nice increment:
/// 10 gives a thread about a tenth of a core's share against one thread at the default).
pub const BACKGROUND_NICE: i32 = 10;

/// The process's pool: built on first use, one thread per core.
fn pool() -> Option<&'static rayon::ThreadPool> {
    static POOL: OnceLock<Option<rayon::ThreadPool>> = OnceLock::new();
    POOL.get_or_init(|| {
        let threads = std::thread::available_parallelism().map_or(2, std::num::NonZero::get);
        match rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("scope-background-{i}"))
            .start_handler(|_| lower_priority())
            .build()
        {
            Ok(p) => Some(p),
            Err(e) => {
                tracing::warn!(error = %e, "no background pool: background work runs on the blocking pool");
                None
            }
        }
    })
    .as_ref()
}

/// Lowers the calling thread's priority by [`BACKGROUND_NICE`] (Linux: nice is per thread).
fn lower_priority() {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: `gettid` has no preconditions; `setpriority` on the calling thread's own id
        // only changes its scheduling weight, and a failure is reported, not undefined.
        let rc = unsafe {
            let tid = libc::gettid();
            let now = libc::getpriority(libc::PRIO_PROCESS, tid as libc::id_t);
            libc::setpriority(
                libc::PRIO_PROCESS,
                tid as libc::id_t,
                (now + BACKGROUND_NICE).min(19),
            )
        };
        if rc != 0 {
            tracing::debug!(
                error = %std::io::Error::last_os_error(),
                "background thread keeps its priority"
            );
        }
    }
}

/// Runs `job` on the background pool (on the blocking pool when there is none) and returns
/// its result.
///
/// # Errors
/// The job's panic payload when it panicked (or, on the blocking pool, when the runtime shut
/// down before it ran).
pub async fn run<T, F>(job: F) -> Result<T, Box<dyn Any + Send>>
where
    T: Send + 'static,
    F: FnOnce() -> T + Send + 'static,
{
    let Some(pool) = pool() else {
        return blocking(job).await;
    };
    let (tx, rx) = tokio::sync::oneshot::channel();
    let span = tracing::Span::current();
    pool.spawn_fifo(move || {
        let out = span.in_scope(|| std::panic::catch_unwind(std::panic::AssertUnwindSafe(job)));
        // The caller's span is let go before the caller hears back: a low-priority thread may
        // wait long for the CPU after the send, and the span (say the call's, under its step)
        // would stay open until it ran again.
        drop(span);
        // The caller may have gone (its episode was dropped): nothing waits for the result.
        let _ = tx.send(out);
    });
    rx.await
        .unwrap_or_else(|_| Err(Box::new("the background pool dropped the job".to_owned())))
}

/// Runs `job` on tokio's blocking pool (work a caller waits for, at the episodes' priority)
/// and returns its result as [`run`] does.
///
/// # Errors
/// The job's panic payload when it panicked, or a message when the runtime shut down before
/// the job ran.
pub async fn blocking<T, F>(job: F) -> Result<T, Box<dyn Any + Send>>
where
    T: Send + 'static,
    F: FnOnce() -> T + Send + 'static,
{
    tokio::task::spawn_blocking(job).await.map_err(|e| {
        if e.is_panic() {
            e.into_panic()
        } else {
            Box::new(format!("the blocking job did not finish: {e}")) as Box<dyn Any + Send>
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_job_returns_its_value_and_runs_on_a_background_thread() {
        let (v, name) = run(|| (6 * 7, std::thread::current().name().map(str::to_owned)))
            .await
            .unwrap_or_else(|_| panic!("the job panicked"));
        assert_eq!(v, 42);
        assert!(
            name.is_some_and(|n| n.starts_with("scope-background-")),
            "the job ran off the pool"
        );
    }

    #[tokio::test]
    async fn a_panicking_job_gives_its_panic_to_the_caller() {
        let r = run(|| -> u32 { panic!("boom in the background") }).await;
        let p = r.err().unwrap_or_else(|| Box::new(()));
        assert_eq!(
            crate::supervise::panic_message(&*p),
            "boom in the background"
        );
    }

    #[cfg(target_os = "linux")]
    #[tokio::test]
    async fn its_threads_run_at_a_lower_priority_than_the_caller() {
        // SAFETY: as in `lower_priority`.
        let mine = unsafe { libc::getpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t) };
        let theirs = run(|| unsafe {
            // SAFETY: as in `lower_priority`.
            libc::getpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t)
        })
        .await
        .unwrap_or_else(|_| panic!("the job panicked"));
        assert_eq!(theirs, (mine + BACKGROUND_NICE).min(19));
    }
}
