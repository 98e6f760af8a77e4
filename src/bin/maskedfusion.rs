//! `maskedfusion`: convert weights, pre-process, estimate, render, train and evaluate (native).

fn main() {
    #[cfg(all(feature = "native", not(target_arch = "wasm32")))]
    maskedfusion::cli::main();
}
