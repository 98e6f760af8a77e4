#!/usr/bin/env bash
# Coverage-guided fuzzing of every entry point that takes user bytes (cargo-fuzz + libFuzzer,
# AddressSanitizer, nightly toolchain): image and depth decoding, intrinsics (JSON, K, GL
# projections), model bundles, .pth checkpoints, and the pre-processing + pose pipeline.
#   scripts/fuzz.sh [SECONDS_PER_TARGET (default 60)] [TARGET...]
# The working corpus grows in .work/fuzz/corpus/<target>/ (seeded by the `seeds` binary, see
# fuzz/src/seeds.rs); crashing inputs land in .work/fuzz/artifacts/<target>/. After a fix, copy a
# crash into tests/data/fuzz/<target>/: tests/fuzz_regressions.rs replays them on every test run.
# Not part of `npm test`: the sanitizer build of burn takes tens of minutes on 2 cores the first time.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
export CARGO_TARGET_DIR="${MF_FUZZ_TARGET_DIR:-$HOME/.cache/maskedfusion/fuzz-target}"
seconds="${1:-60}"
shift || true
all=(rgb_image depth_image intrinsics bundle pth preprocess)
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=("${all[@]}")
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked
fixtures="$(realpath "${MF_REFERENCE_FIXTURES:-../shared/fixtures/reference}")"
objects="$(realpath "${MF_OBJECTS:-../shared/objects/lm}")"
triple=x86_64-unknown-linux-gnu

cargo +nightly fuzz build -O --debug-assertions
work=.work/fuzz
if [ ! -d "$work/corpus" ]; then
  "$CARGO_TARGET_DIR/$triple/release/seeds" "$work/corpus" "$objects" "$fixtures"
fi
for t in "${targets[@]}"; do
  mkdir -p "$work/artifacts/$t"
  max_len=65536
  [ "$t" = pth ] && max_len=1200000
  echo "== $t: ${seconds}s"
  # The binary `cargo fuzz run` would start, started directly (no rebuild check per target).
  "$CARGO_TARGET_DIR/$triple/release/$t" "$work/corpus/$t" \
    -max_total_time="$seconds" -max_len="$max_len" -rss_limit_mb=2048 -malloc_limit_mb=1024 -timeout=30 \
    -artifact_prefix="$work/artifacts/$t/" -print_final_stats=1 2>&1 | tee "$work/$t.log" | grep -E "^(#[0-9]+ +DONE|stat::|==[0-9]+==|SUMMARY|Done)" || true
done
