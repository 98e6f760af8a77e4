# The nightly toolchain of the threaded wasm build (sourced by setup.sh and build.sh). Shared memory
# needs std rebuilt with atomics (`-Z build-std`), which only nightly does; pinned so that CI and the
# persistent target dir keep one compiler.
MF_NIGHTLY=nightly-2026-11-11
# The threaded build's target features and link flags: shared, imported memory with room for the
# reference networks (4 GiB, the wasm32 limit), and the thread-local-storage symbols that
# wasm-bindgen's thread support initialises on each thread (rustc does not ask wasm-ld for them).
MF_THREADS_RUSTFLAGS="-C target-feature=+simd128,+atomics,+bulk-memory,+mutable-globals -C link-arg=--shared-memory -C link-arg=--import-memory -C link-arg=--max-memory=4294967296 -C link-arg=--export=__wasm_init_tls -C link-arg=--export=__tls_size -C link-arg=--export=__tls_align -C link-arg=--export=__tls_base"
