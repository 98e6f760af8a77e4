#!/usr/bin/env bash
# Builds the npm package into pkg/: the wasm32 library through wasm-bindgen (pkg/wasm/), then the
# TypeScript SDK (js/ → pkg/). `--release` also shrinks the wasm with wasm-opt -Oz (35 → 18.6 MB,
# gzip 5.6 → 4.7 MB; about 4 minutes on 2 idle cores); without it the wasm is the plain release build.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/maskedfusion/target}"

optimize=0
for arg in "$@"; do
  case "$arg" in
    --release) optimize=1 ;;
    *) echo "build.sh: unknown argument $arg (known: --release)" >&2; exit 2 ;;
  esac
done

cargo build --release --target wasm32-unknown-unknown --lib
wasm="$CARGO_TARGET_DIR/wasm32-unknown-unknown/release/maskedfusion.wasm"
if [ "$optimize" = 1 ]; then
  # Before wasm-bindgen, not after: Debian's binaryen (v108) breaks the externref table that
  # wasm-bindgen adds (instantiation then fails in Table.set). v108 also needs the features spelled out.
  tmp=$(mktemp -d)
  trap 'rm -rf "$tmp"' EXIT
  wasm-opt -Oz --enable-simd --enable-bulk-memory --enable-nontrapping-float-to-int --enable-sign-ext \
    --enable-mutable-globals --enable-multivalue --enable-reference-types -o "$tmp/maskedfusion.wasm" "$wasm"
  wasm="$tmp/maskedfusion.wasm"
fi
rm -rf pkg
wasm-bindgen --target web --out-name maskedfusion --out-dir pkg/wasm "$wasm"
npx tsc -p js/tsconfig.json
node scripts/check-pkg.mjs
