//! glibc malloc tuned for training: keep freed memory instead of handing it back to the kernel.
//!
//! candle allocates and frees a few hundred KB per tensor op; with glibc's defaults each such
//! buffer above the mmap threshold is mmapped and unmapped, and a heap top above the trim
//! threshold is returned, so every minibatch page-faults and zeroes its memory again (about a
//! fifth of a PPO update here, and most of its run-to-run spread; issue 18). Numerics do not
//! change: only where the bytes come from.

/// Raises glibc's mmap threshold to 32 MiB and its trim threshold to 256 MiB (both fixed, which
/// also turns off glibc's dynamic adjustment). Call once at start, before other threads exist.
/// A no-op where the C library is not glibc.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // glibc's <malloc.h>: M_TRIM_THRESHOLD = -1, M_MMAP_THRESHOLD = -3.
        extern "C" {
            fn mallopt(param: i32, value: i32) -> i32;
        }
        const M_TRIM_THRESHOLD: i32 = -1;
        const M_MMAP_THRESHOLD: i32 = -3;
        // SAFETY: mallopt only sets two of malloc's tuning parameters; it is called before any
        // other thread exists, and both values are within glibc's accepted ranges (the mmap
        // threshold's maximum is 32 MiB on 64-bit).
        unsafe {
            mallopt(M_MMAP_THRESHOLD, 32 << 20);
            mallopt(M_TRIM_THRESHOLD, 256 << 20);
        }
    }
}
