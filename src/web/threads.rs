//! The CPU backend's threads in the browser (feature `threads`, a build with shared memory).
//!
//! rayon's global pool runs burn-flex, gemm and the Winograd transforms. A browser has no
//! `std::thread::spawn`, so the pool's threads are handed to Web Workers instead: the SDK's
//! estimator worker starts one worker per extra pool thread on the same module and memory, each
//! calls [`run_pool_thread`] and waits there, and then the estimator worker calls
//! [`build_thread_pool`], which makes the estimator worker pool thread 0 and hands each waiting
//! worker a thread body (`js/pool.ts`). Pool threads block while they wait for work or for each
//! other, which a worker may do (`Atomics.wait`); the page's main thread may not, so threads need
//! `worker: true`.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Mutex, OnceLock};
use wasm_bindgen::prelude::*;

/// The most pool threads [`build_thread_pool`] accepts.
pub const MAX_THREADS: usize = 64;

/// Thread bodies on their way from [`build_thread_pool`] to the workers in [`run_pool_thread`].
struct Queue {
    send: Mutex<Sender<rayon::ThreadBuilder>>,
    recv: Mutex<Receiver<rayon::ThreadBuilder>>,
}

fn queue() -> &'static Queue {
    static QUEUE: OnceLock<Queue> = OnceLock::new();
    QUEUE.get_or_init(|| {
        let (send, recv) = channel();
        Queue { send: Mutex::new(send), recv: Mutex::new(recv) }
    })
}

/// The pool's size once built; 0 before.
static BUILT: AtomicUsize = AtomicUsize::new(0);

fn pool_error(message: &str) -> JsValue {
    super::code_error("WORKER", message)
}

/// Builds rayon's global pool with `threads` threads: the calling thread (the estimator worker,
/// which thus works on its own parallel loops instead of idling while they run) and `threads − 1`
/// others, whose bodies go to the workers that wait in [`run_pool_thread`]. Returns once every
/// thread runs, so those workers must already be waiting. Once per module instance, before any
/// parallel work (rayon would otherwise have made itself a one-thread pool, and this is then an
/// error).
#[wasm_bindgen(js_name = buildThreadPool)]
pub fn build_thread_pool(threads: usize) -> Result<(), JsValue> {
    if !(1..=MAX_THREADS).contains(&threads) {
        return Err(super::code_error("INVALID_ARGUMENT", &format!("threads must be 1 to {MAX_THREADS}, got {threads}")));
    }
    if BUILT.load(Ordering::Acquire) != 0 {
        return Err(pool_error("the thread pool was already built"));
    }
    let send = queue().send.lock().map_err(|_| pool_error("the thread pool's queue is poisoned"))?.clone();
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .use_current_thread()
        .thread_name(|i| format!("maskedfusion-pool-{i}"))
        .spawn_handler(move |thread| send.send(thread).map_err(|e| std::io::Error::other(e.to_string())))
        .build_global()
        .map_err(|e| pool_error(&format!("cannot build the thread pool: {e}")))?;
    BUILT.store(threads, Ordering::Release);
    Ok(())
}

/// Waits for one thread body of [`build_thread_pool`] and runs it on the calling worker. It
/// returns only if the pool ends, which the global pool never does, so the worker is given over
/// to it for good.
#[wasm_bindgen(js_name = runPoolThread)]
pub fn run_pool_thread() -> Result<(), JsValue> {
    let thread = {
        let recv = queue().recv.lock().map_err(|_| pool_error("the thread pool's queue is poisoned"))?;
        recv.recv().map_err(|_| pool_error("the thread pool's queue was closed"))?
    };
    thread.run();
    Ok(())
}

/// The number of threads the CPU backend uses: the pool's size once built, else 1.
#[wasm_bindgen(js_name = poolThreads)]
pub fn pool_threads() -> usize {
    BUILT.load(Ordering::Acquire).max(1)
}

/// The module's shared linear memory, which the pool's workers instantiate the module on.
#[wasm_bindgen(js_name = sharedMemory)]
pub fn shared_memory() -> JsValue {
    wasm_bindgen::memory()
}
