//! The native binaries' allocator (the CLI and the benchmarks install it; a library does not
//! choose its users' allocator, so native users of the crate decide for themselves).
//!
//! A pass of the networks allocates and frees a few hundred MB of activations. glibc's malloc
//! returns those large blocks to the kernel and faults them in again, zeroed, on the next pass:
//! `perf stat -e page-faults cargo bench --bench networks -- flex` counts 640k faults with it
//! (`clear_page` alone was 12 % of a reference PoseNet pass). mimalloc with purging turned off
//! keeps freed memory mapped: 700 faults. In wasm the allocator never returns memory anyway.
//!
//! ```ignore
//! #[global_allocator]
//! static ALLOCATOR: maskedfusion::alloc::MiMalloc = maskedfusion::alloc::MiMalloc;
//! fn main() { maskedfusion::alloc::keep_freed_memory(); /* … */ }
//! ```

pub use mimalloc::MiMalloc;

/// `mi_option_purge_delay` in mimalloc's `mi_option_e` (v3 header of the pinned libmimalloc-sys
/// 0.1.49, which does not export the constant): milliseconds before freed memory is decommitted,
/// `-1` for never.
const PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Tells mimalloc to keep freed memory committed for the rest of the process (it stays reusable
/// by later allocations; the process's resident size is its peak). Call it first thing in `main`.
pub fn keep_freed_memory() {
    // SAFETY: setting an option is thread-safe and valid at any time.
    unsafe { libmimalloc_sys::mi_option_set(PURGE_DELAY, -1) }
}

/// The current purge delay (ms; `-1` = never).
pub fn purge_delay() -> i64 {
    // SAFETY: reading an option is thread-safe and valid at any time.
    unsafe { libmimalloc_sys::mi_option_get(PURGE_DELAY) as i64 }
}

#[cfg(test)]
mod tests {
    #[test]
    fn purge_delay_index_names_the_purge_delay() {
        // The next index is `mi_option_use_numa_nodes` (exported); the purge delay precedes it,
        // and starts at its default of 1000 ms (v3's `options.c`; unless MIMALLOC_PURGE_DELAY is set).
        assert_eq!(libmimalloc_sys::mi_option_use_numa_nodes - 1, super::PURGE_DELAY);
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
            assert_eq!(super::purge_delay(), 1000);
        }
        super::keep_freed_memory();
        assert_eq!(super::purge_delay(), -1);
    }
}
