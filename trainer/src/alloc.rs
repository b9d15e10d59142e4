//! The process allocator for training: mimalloc, told never to hand freed memory back to the
//! kernel.
//!
//! A training step allocates and frees the same few hundred tensors, megabytes each, every step.
//! glibc's allocator serves them from fresh `mmap`s and mimalloc by default purges freed pages
//! after a second, so either way the next step faults the pages back in and the kernel zeroes
//! them: 35,000 page faults and 14 % of the CPU time of seven small-size steps with mimalloc's
//! default, 400,000 with glibc's (BENCHMARKS.md, training step). A trainer's memory peaks at the
//! same size every step, so keeping it costs nothing a later step would not take back anyway.
//!
//! Binaries that train declare `#[global_allocator] static A: trainer::alloc::Allocator =
//! trainer::alloc::Allocator;` and call [`keep_freed_memory`] first thing in `main`.

/// The allocator to declare as the binary's `#[global_allocator]`.
pub use mimalloc::MiMalloc as Allocator;

/// mimalloc's `mi_option_purge_delay` (position in `mi_option_t`, mimalloc.h of v3; the Rust
/// bindings do not list it): milliseconds before freed memory is purged, `-1` for never.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Makes mimalloc keep freed memory for reuse instead of purging it (see the module docs).
/// Harmless when mimalloc is not the global allocator: only its own option changes.
#[allow(unsafe_code)]
pub fn keep_freed_memory() {
    // SAFETY: `mi_option_set` only stores an integer option; any value is valid for it.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) }
}

/// The current purge delay in milliseconds (`-1`: never), for tests and logs.
#[allow(unsafe_code)]
pub fn purge_delay_ms() -> std::ffi::c_long {
    // SAFETY: `mi_option_get` only reads an integer option.
    unsafe { libmimalloc_sys::mi_option_get(MI_OPTION_PURGE_DELAY) }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Option 15 is the purge delay: it reads mimalloc v3's documented default of 1000 ms (unless
    /// the environment overrides it) and -1 once set.
    #[test]
    fn the_purge_delay_option_is_the_one_set() {
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
            assert_eq!(purge_delay_ms(), 1000, "option 15 is not mimalloc v3's purge delay");
        }
        keep_freed_memory();
        assert_eq!(purge_delay_ms(), -1);
    }
}
