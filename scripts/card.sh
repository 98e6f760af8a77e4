#!/usr/bin/env bash
# Measures a model bundle on every row of the model card's accuracy tables (models/README.md) and
# writes the tables: OUT/rows/<row>.json (eval's full report per row) and OUT/card.md.
#
#   scripts/card.sh MODEL.mfb OUT [--data DIR] [--bin BINARY] [--only REGEX]
#
# The held-out renders (the test split, seed 1000, and the cluttered test split, seed 1011) are
# rendered into DIR (default OUT/../data) when missing: the renders are deterministic, so they
# are the card's. BINARY defaults to the release build of the CLI; --only measures the rows whose
# name matches REGEX; rows already measured in OUT are kept. The real LM-O frames come from
# ../shared/data/lmo-dev. Compare two runs (an f16 copy against its f32 file, a new checkpoint
# against the shipped one) with `python3 scripts/card_tables.py --compare OUT_A OUT_B`.
set -euo pipefail
cd "$(dirname "$0")/.."
usage() { sed -n 2,12p "$0" >&2; exit 2; }
[ $# -ge 2 ] || usage
model=$(realpath "$1"); out=$(realpath -m "$2"); shift 2
data="$out/../data"; bin="${CARGO_TARGET_DIR:-target}/release/maskedfusion"; only="."
while [ $# -gt 0 ]; do
  case "$1" in
    --data) data="$2"; shift 2 ;;
    --bin) bin="$2"; shift 2 ;;
    --only) only="$2"; shift 2 ;;
    *) usage ;;
  esac
done
shared="$(realpath -m ../shared)"
objects="$shared/objects/lm"; hope="$shared/objects/hope"; lmo="$shared/data/lmo-dev"
for d in "$objects" "$hope" "$lmo"; do
  [ -d "$d" ] || { echo "card: $d is missing (the shared folder beside the repository)" >&2; exit 1; }
done
[ -x "$bin" ] || { echo "card: no binary at $bin (cargo build --release --bin maskedfusion, or --bin)" >&2; exit 1; }
mkdir -p "$data" "$out/rows"
data=$(realpath "$data")

render() { # name, render arguments
  local name=$1; shift
  if [ ! -d "$data/$name/train_synt" ]; then
    echo "card: rendering $name"
    "$bin" render --objects "$objects" --out "$data/$name" "$@" > "$out/render-$name.log" 2>&1
  fi
}
render TEST --scenes 5 --images-per-scene 20 --seed 1000
render CLUTTEST --distractors "$hope" --scenes 5 --images-per-scene 20 --seed 1011

everything="--vote mean --icp 30 --hypotheses 8 --turns 4 --segnet-flip --segnet-blobs --segnet-grow"
everything100="${everything/--icp 30/--icp 100}"
demo="--vote mean --icp 30 --hypotheses 8 --turns 4 --segnet-blobs --segnet-grow"
# row | split | masks | options (the card's rows, in its order)
rows=(
  "test-gt|TEST|gt|"
  "test-gt-icp|TEST|gt|--icp 30"
  "test-seg|TEST|pipeline|"
  "test-seg-icp|TEST|pipeline|--icp 30"
  "clut-gt|CLUTTEST|gt|"
  "clut-seg|CLUTTEST|pipeline|"
  "lmo-gt|LMO|gt|"
  "lmo-gt-icp|LMO|gt|--icp 30"
  "lmo-seg|LMO|pipeline|"
  "lmo-seg-icp|LMO|pipeline|--icp 30"
  "test-gt-vote|TEST|gt|--vote mean"
  "test-gt-vote-icp-hyp|TEST|gt|--vote mean --icp 30 --hypotheses 8"
  "test-gt-vote-icp-hyp-flips|TEST|gt|--vote mean --icp 30 --hypotheses 8 --flips"
  "test-gt-vote-icp-hyp-turns|TEST|gt|--vote mean --icp 30 --hypotheses 8 --turns 4"
  "test-gt-vote-icp100-hyp-turns|TEST|gt|--vote mean --icp 100 --hypotheses 8 --turns 4"
  "test-seg-vote|TEST|pipeline|--vote mean"
  "test-seg-vote-grow|TEST|pipeline|--vote mean --segnet-grow"
  "test-seg-all|TEST|pipeline|$everything"
  "test-seg-all-icp100|TEST|pipeline|$everything100"
  "test-seg-demo|TEST|pipeline|$demo"
  "test-seg-demo-filter|TEST|pipeline|$demo --min-pixels 500 --min-depth-fit -0.2"
  "clut-gt-vote-icp-hyp|CLUTTEST|gt|--vote mean --icp 30 --hypotheses 8"
  "clut-gt-vote-icp-hyp-flips|CLUTTEST|gt|--vote mean --icp 30 --hypotheses 8 --flips"
  "clut-gt-vote-icp-hyp-turns|CLUTTEST|gt|--vote mean --icp 30 --hypotheses 8 --turns 4"
  "clut-gt-vote-icp100-hyp-turns|CLUTTEST|gt|--vote mean --icp 100 --hypotheses 8 --turns 4"
  "clut-seg-vote-grow|CLUTTEST|pipeline|--vote mean --segnet-grow"
  "clut-seg-all|CLUTTEST|pipeline|$everything"
  "clut-seg-all-icp100|CLUTTEST|pipeline|$everything100"
  "lmo-gt-vote-icp-hyp|LMO|gt|--vote mean --icp 30 --hypotheses 8"
  "lmo-gt-vote-icp-hyp-flips|LMO|gt|--vote mean --icp 30 --hypotheses 8 --flips"
  "lmo-gt-vote-icp-hyp-turns|LMO|gt|--vote mean --icp 30 --hypotheses 8 --turns 4"
  "lmo-gt-vote-icp100-hyp-turns|LMO|gt|--vote mean --icp 100 --hypotheses 8 --turns 4"
  "lmo-seg-vote-grow|LMO|pipeline|--vote mean --segnet-grow"
  "lmo-seg-all|LMO|pipeline|$everything"
  "lmo-seg-all-icp100|LMO|pipeline|$everything100"
)
for spec in "${rows[@]}"; do
  IFS='|' read -r tag split masks opts <<< "$spec"
  [[ "$tag" =~ $only ]] || continue
  [ -s "$out/rows/$tag.json" ] && continue
  case "$split" in
    LMO) dataset="$lmo" ;;
    *) dataset="$data/$split/train_synt" ;;
  esac
  echo "card: $tag"
  # shellcheck disable=SC2086
  "$bin" eval --dataset "$dataset" --objects "$objects" --model "$model" --refine 0 --masks "$masks" $opts \
    --json "$out/rows/$tag.json.part" > "$out/rows/$tag.log" 2>&1
  mv "$out/rows/$tag.json.part" "$out/rows/$tag.json"
done
python3 scripts/card_tables.py "$out" > "$out/card.md"
echo "card: $out/card.md"
