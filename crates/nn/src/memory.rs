//! Process-wide memory settings for candle's allocation pattern.
//!
//! candle allocates a fresh buffer for every tensor operation. With glibc's default settings,
//! buffers above a (dynamic) threshold come straight from `mmap` and go back with `munmap`, and
//! the heap top is trimmed eagerly, so the same few hundred kilobytes are faulted in again on
//! every operation: measured on a Pendulum PPO update, about a quarter of the time went to page
//! faults. Keeping freed memory in the heap removes that (the process keeps its peak heap size,
//! which for training is the working set anyway). This is a process-wide setting, so the
//! library never applies it by itself: the binary (or a test, an example, a benchmark) calls
//! [`keep_freed_memory`] once at start-up.

/// Tells glibc's `malloc` to serve buffers up to 32 MiB from the heap and not to trim it
/// (`M_MMAP_THRESHOLD`, `M_TRIM_THRESHOLD`, `M_TOP_PAD`). Returns `true` if the settings were
/// applied; `false` where the C library is not glibc (nothing is changed there).
pub fn keep_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const M_TRIM_THRESHOLD: i32 = -1;
        const M_TOP_PAD: i32 = -2;
        const M_MMAP_THRESHOLD: i32 = -3;
        unsafe extern "C" {
            fn mallopt(param: i32, value: i32) -> i32;
        }
        // SAFETY: `mallopt` only changes allocator tunables; it is safe to call at any time.
        unsafe {
            let a = mallopt(M_MMAP_THRESHOLD, 32 << 20);
            let b = mallopt(M_TRIM_THRESHOLD, i32::MAX);
            let c = mallopt(M_TOP_PAD, 64 << 20);
            a == 1 && b == 1 && c == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}
