#!/usr/bin/env bash
# Installs, idempotently, what the tests need and a fresh machine lacks: the wasm32 target, the
# pinned nightly of the threaded wasm build,
# wasm-bindgen-cli pinned to the wasm-bindgen version in Cargo.lock, wasm-pack, and Debian's
# chromium + chromium-driver + binaryen (wasm-opt). Nothing is downloaded at test time.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"

if ! command -v chromium >/dev/null || ! command -v chromedriver >/dev/null || ! command -v wasm-opt >/dev/null; then
  echo "setup: installing chromium, chromium-driver, binaryen"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver binaryen >/dev/null
fi

if ! rustup target list --installed | grep -qx wasm32-unknown-unknown; then
  echo "setup: adding the wasm32-unknown-unknown target"
  rustup target add wasm32-unknown-unknown
fi

# The threaded wasm build's pinned nightly, with the std sources it rebuilds (scripts/toolchain.sh).
source scripts/toolchain.sh
if ! rustup run "$MF_NIGHTLY" rustc --version >/dev/null 2>&1 \
  || ! rustup component list --installed --toolchain "$MF_NIGHTLY" 2>/dev/null | grep -q '^rust-src' \
  || ! rustup target list --installed --toolchain "$MF_NIGHTLY" 2>/dev/null | grep -qx wasm32-unknown-unknown; then
  echo "setup: installing $MF_NIGHTLY (rust-src, wasm32-unknown-unknown) for the threaded wasm build"
  rustup toolchain install "$MF_NIGHTLY" --profile minimal --component rust-src --target wasm32-unknown-unknown
fi

wb_version=$(awk '/^name = "wasm-bindgen"$/{getline; gsub(/version = |"/, ""); print; exit}' Cargo.lock)
if [ -z "$wb_version" ]; then
  echo "setup: cannot read the wasm-bindgen version from Cargo.lock" >&2
  exit 1
fi
if ! wasm-bindgen --version 2>/dev/null | grep -q " $wb_version\$"; then
  echo "setup: installing wasm-bindgen-cli $wb_version"
  # No --locked: with it, resolution fails on webpki-roots.
  cargo install wasm-bindgen-cli --version "$wb_version" --force
fi

if ! command -v wasm-pack >/dev/null; then
  echo "setup: installing wasm-pack"
  cargo install wasm-pack
fi

if [ -f package-lock.json ] && [ ! -d node_modules ]; then
  npm ci --no-audit --no-fund
fi
