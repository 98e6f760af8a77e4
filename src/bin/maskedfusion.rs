//! `maskedfusion`: convert weights, pre-process, estimate, render, train and evaluate (native).

// mimalloc, which keeps freed activations mapped between passes (see `maskedfusion::alloc`).
#[cfg(all(feature = "native", not(target_arch = "wasm32")))]
#[global_allocator]
static ALLOCATOR: maskedfusion::alloc::MiMalloc = maskedfusion::alloc::MiMalloc;

fn main() {
    #[cfg(all(feature = "native", not(target_arch = "wasm32")))]
    {
        maskedfusion::alloc::keep_freed_memory();
        maskedfusion::cli::main();
    }
}
