//! The thread pool the Python binding runs every kernel on: owned by this module, sized by
//! [`set_num_threads`], and re-created in a forked child.
//!
//! rayon's global pool cannot be used from a process forked after it started (a
//! `torch.utils.data.DataLoader` worker, a `multiprocessing` fork): the child inherits the pool's
//! bookkeeping but none of its threads, so the first parallel kernel waits forever for workers
//! that do not exist. Here each pool is tagged with the id of the process that built it; a
//! process that finds a pool from another process (its parent) leaves it untouched, including its
//! lock, which a parent thread may have held at the fork, and builds its own. The plain Rust
//! kernels stay pool-agnostic: they run on whichever rayon pool calls them.

use std::num::NonZeroUsize;
use std::ptr;
use std::sync::atomic::{AtomicPtr, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use rayon::{ThreadPool, ThreadPoolBuildError, ThreadPoolBuilder};

/// Threads asked for by [`set_num_threads`]; 0 = rayon's default (`RAYON_NUM_THREADS`, else one
/// per core). An atomic, not a lock, so that a forked child reads it safely.
static REQUESTED_THREADS: AtomicUsize = AtomicUsize::new(0);

/// The pool of the process that built it (null until the first kernel).
static CURRENT: AtomicPtr<ProcessPool> = AtomicPtr::new(ptr::null_mut());

struct ProcessPool {
    pid: u32,
    /// The pool and the thread count it was built for; `None` until first use and after a
    /// change of the thread count.
    pool: Mutex<Option<(usize, Arc<ThreadPool>)>>,
}

/// This process's [`ProcessPool`]. One inherited from a parent is left as it is (deliberately
/// leaked: its threads do not exist here, so it must never be dropped or locked).
fn process_pool() -> &'static ProcessPool {
    let pid = std::process::id();
    loop {
        let current = CURRENT.load(Ordering::Acquire);
        // SAFETY: a non-null CURRENT always points to a leaked, never-freed ProcessPool.
        if let Some(found) = unsafe { current.as_ref() } {
            if found.pid == pid {
                return found;
            }
        }
        let fresh = Box::into_raw(Box::new(ProcessPool {
            pid,
            pool: Mutex::new(None),
        }));
        match CURRENT.compare_exchange(current, fresh, Ordering::AcqRel, Ordering::Acquire) {
            // SAFETY: `fresh` is now published and never freed.
            Ok(_) => return unsafe { &*fresh },
            // Another thread of this process published its own first: free ours (never shared)
            // and use that one.
            // SAFETY: `fresh` came from Box::into_raw above and nobody else has seen it.
            Err(_) => drop(unsafe { Box::from_raw(fresh) }),
        }
    }
}

/// The pool for the current thread count, built on first use.
fn pool() -> Result<Arc<ThreadPool>, ThreadPoolBuildError> {
    let requested = REQUESTED_THREADS.load(Ordering::Acquire);
    let mut slot = process_pool()
        .pool
        .lock()
        .unwrap_or_else(PoisonError::into_inner);
    if let Some((threads, pool)) = slot.as_ref() {
        if *threads == requested {
            return Ok(Arc::clone(pool));
        }
    }
    let pool = Arc::new(
        ThreadPoolBuilder::new()
            .num_threads(requested)
            .thread_name(|i| format!("fastervoxelpose-{i}"))
            .build()?,
    );
    // A replaced pool's threads end once the kernels still running on it return.
    *slot = Some((requested, Arc::clone(&pool)));
    Ok(pool)
}

/// Runs `op` on this process's pool: every rayon call inside it uses that pool.
///
/// # Errors
/// When the pool's threads cannot be started.
pub fn install<R: Send>(op: impl FnOnce() -> R + Send) -> Result<R, ThreadPoolBuildError> {
    Ok(pool()?.install(op))
}

/// Sets the threads of later kernels; `None` = rayon's default (`RAYON_NUM_THREADS`, else one
/// per core). Kernels already running finish on the pool they started on. Process-wide, and
/// inherited by forked children.
pub fn set_num_threads(threads: Option<NonZeroUsize>) {
    REQUESTED_THREADS.store(threads.map_or(0, NonZeroUsize::get), Ordering::Release);
}

/// The threads asked for with [`set_num_threads`] (`None`: the default).
pub fn requested_num_threads() -> Option<NonZeroUsize> {
    NonZeroUsize::new(REQUESTED_THREADS.load(Ordering::Acquire))
}

/// The threads that kernels run on now.
///
/// # Errors
/// When the pool's threads cannot be started.
pub fn num_threads() -> Result<usize, ThreadPoolBuildError> {
    Ok(pool()?.current_num_threads())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    // One test, because the thread count is process-wide.
    #[test]
    fn the_pool_follows_the_requested_thread_count_and_runs_kernels_on_it() {
        set_num_threads(NonZeroUsize::new(3));
        assert_eq!(requested_num_threads(), NonZeroUsize::new(3));
        assert_eq!(num_threads().unwrap(), 3);
        let names: Vec<String> = install(|| {
            (0..64)
                .into_par_iter()
                .map(|_| std::thread::current().name().unwrap_or("").to_string())
                .collect()
        })
        .unwrap();
        assert!(names.iter().all(|n| n.starts_with("fastervoxelpose-")));
        let sum: u64 = install(|| (0..1000u64).into_par_iter().sum()).unwrap();
        assert_eq!(sum, 499_500);
        set_num_threads(NonZeroUsize::new(1));
        assert_eq!(num_threads().unwrap(), 1);
        assert_eq!(install(rayon::current_num_threads).unwrap(), 1);
        set_num_threads(None);
        assert_eq!(requested_num_threads(), None);
        assert!(num_threads().unwrap() >= 1);
    }
}
