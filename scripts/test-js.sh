#!/usr/bin/env bash
# The TypeScript SDK's tests: builds pkg/ (wasm-bindgen output + compiled SDK), writes the untrained
# test model into the git-ignored .work/models/, runs the browser tests (node --test, headless
# Chromium through playwright-core, SwiftShader WebGPU) and then the packaging test.
# MF_OBJECTS: the BOP models folder of the test model (default ../shared/objects/lm).
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/maskedfusion/target}"
export MF_OBJECTS="$(realpath "${MF_OBJECTS:-../shared/objects/lm}")"

if [ ! -d node_modules ]; then
  npm ci --no-audit --no-fund
fi
bash scripts/build.sh

# Regenerated every run, so that it always matches the bundle format of the wasm under test.
cargo build --release --bin maskedfusion
mkdir -p .work/models
"$CARGO_TARGET_DIR/release/maskedfusion" init-bundle --objects "$MF_OBJECTS" --out .work/models/lite.mfb >/dev/null

node --test --test-concurrency=1 --test-timeout=900000 tests/js/*.test.mjs
bash scripts/test-pack.sh
