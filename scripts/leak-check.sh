#!/usr/bin/env bash
# The native memory loop (tests/memory.rs) under valgrind's memcheck: fails on any definite or
# indirect leak and on invalid reads/writes. Slow (~40× native), so not part of `npm test`; the same
# loop runs there under the counting allocator. MF_MEMORY_CALLS (default 20 here) sets the calls
# per backend; extra arguments go to the test binary (e.g. `flex` to run one backend).
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/maskedfusion/target}"
export MF_MEMORY_CALLS="${MF_MEMORY_CALLS:-20}"
command -v valgrind >/dev/null || { echo "leak-check.sh: valgrind is not installed (apt-get install valgrind)" >&2; exit 1; }
bin=$(cargo test --release --test memory --no-run --message-format=json 2>/dev/null \
  | node -e 'let s="";process.stdin.on("data",d=>s+=d).on("end",()=>{for(const l of s.split("\n")){try{const m=JSON.parse(l);if(m.executable&&m.target.name==="memory")console.log(m.executable)}catch{}}})')
[ -n "$bin" ] || { echo "leak-check.sh: could not build tests/memory.rs" >&2; exit 1; }
exec valgrind --tool=memcheck --leak-check=full --show-leak-kinds=definite,indirect \
  --errors-for-leak-kinds=definite,indirect --error-exitcode=1 --num-callers=30 \
  "$bin" --test-threads=1 --nocapture "$@"
