#!/usr/bin/env bash
# The fallback mapper side by side with the careful C++ reference in ../shared/bench: same log,
# same run, best of N each, ratio project / reference (≤ 1.0: the project is at least as fast).
#
#   scripts/bench-vs-ref.sh [--runs N] [--binary PATH] [--log FILE [--res R] [--range M]]...
#
# (--res / --range apply to the --log before them; defaults 0.05 m and 30 m.)
#
# Without --log: the synthetic log of issue 16 (2000 scans × 1081 beams, 180°, 30 m; generated
# with ../shared/bench/gen_clf.py) at 5 cm / 30 m, then MIT CSAIL at 5 cm with 30 m and 3 m beams.
# Times: the reference's wall_s (grid allocation + every insertion) against `map`'s
# insert_seconds (every insertion; the grid grows tile by tile inside it). Both must count the
# same cell updates; a difference is reported. The machine load (uptime) is printed with each
# figure: the machines are shared, only same-run ratios are meaningful.
#
# Skips (exit 0) with a message when ../shared/bench (or $RESCUE_SHARED/bench), a C++ compiler or
# python3 is missing.
set -euo pipefail

repo="$(cd "$(dirname "$0")/.." && pwd)"
# RESCUE_SHARED: where ../shared is when the checkout is not beside it (e.g. a git worktree).
shared="${RESCUE_SHARED:-$repo/../shared}"
work="$repo/target/bench-vs-ref"
runs=3
binary=""
logs=()

while [[ $# -gt 0 ]]; do
  case "$1" in
    --runs) runs="$2"; shift 2 ;;
    --binary) binary="$2"; shift 2 ;;
    --log) logs+=("$2|0.05|30"); shift 2 ;;
    --res|--range)
      [[ ${#logs[@]} -gt 0 ]] || { echo "$1 needs a --log before it" >&2; exit 2; }
      IFS='|' read -r f r m <<<"${logs[-1]}"
      if [[ "$1" == --res ]]; then r="$2"; else m="$2"; fi
      logs[-1]="$f|$r|$m"; shift 2 ;;
    -h|--help) sed -n '2,17p' "$0"; exit 0 ;;
    *) echo "unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done

skip() { echo "SKIPPED bench-vs-ref: $*"; exit 0; }
[[ -f "$shared/bench/ref_bench.cpp" ]] || skip "$shared/bench/ref_bench.cpp not found"
cxx="${CXX:-}"
if [[ -z "$cxx" ]]; then
  for c in g++ clang++ c++; do
    if command -v "$c" >/dev/null 2>&1; then cxx="$c"; break; fi
  done
fi
[[ -n "$cxx" ]] || skip "no C++ compiler (g++, clang++ or c++; or set CXX)"
command -v python3 >/dev/null 2>&1 || skip "python3 not found (it generates the synthetic log)"

mkdir -p "$work"
ref="$work/ref_bench"
if [[ ! -x "$ref" || "$shared/bench/ref_bench.cpp" -nt "$ref" || "$shared/bench/scanio.hpp" -nt "$ref" ]]; then
  echo "building the reference: $cxx -O3 -march=native -std=c++17"
  "$cxx" -O3 -march=native -std=c++17 -o "$ref" "$shared/bench/ref_bench.cpp"
fi
synth="$work/synth-1081.clf"
if [[ ! -f "$synth" ]]; then
  echo "generating the synthetic log"
  python3 "$shared/bench/gen_clf.py" --scans 2000 --beams 1081 --fov 180 --max-range 30 -o "$synth.part"
  mv "$synth.part" "$synth"
fi
if [[ -z "$binary" ]]; then
  echo "building the project: cargo build --release --bin rescue-station"
  (cd "$repo" && cargo build --release --bin rescue-station --quiet)
  binary="$repo/target/release/rescue-station"
fi

if [[ ${#logs[@]} -eq 0 ]]; then
  logs=("$synth|0.05|30")
  csail="$shared/data/mit-csail/mit-csail.clf"
  if [[ -f "$csail" ]]; then
    logs+=("$csail|0.05|30" "$csail|0.05|3")
  else
    echo "note: $csail not found, only the synthetic log"
  fi
fi

field() { tr ' ' '\n' | sed -n "s/^$1=//p"; }
json() { python3 -c "import json,sys; print(json.load(open(sys.argv[1]))[sys.argv[2]])" "$@"; }

printf '\n%-28s %5s %5s %12s %12s %8s  %s\n' log res range "ref best s" "ours best s" ratio "cells (ref / ours), load"
for entry in "${logs[@]}"; do
  IFS='|' read -r log res range <<<"$entry"
  best_ref=""; best_ours=""; ref_cells=""; our_cells=""
  for ((k = 1; k <= runs; k++)); do
    out="$("$ref" --log "$log" --res "$res" --max-range "$range" --trace dda)"
    t="$(field wall_s <<<"$out")"; ref_cells="$(field cells <<<"$out")"
    "$binary" map "$log" --resolution "$res" --reliable "$range" --stats-json "$work/stats.json" >/dev/null 2>&1
    o="$(json "$work/stats.json" insert_seconds)"; our_cells="$(json "$work/stats.json" cells_updated)"
    echo "  run $k: reference $t s, project $o s   ($(uptime | sed 's/.*load average/load/'))"
    best_ref="$(python3 -c "print(min(float(x) for x in '$best_ref $t'.split()))")"
    best_ours="$(python3 -c "print(min(float(x) for x in '$best_ours $o'.split()))")"
  done
  ratio="$(python3 -c "print(f'{$best_ours / $best_ref:.2f}')")"
  same=""; [[ "$ref_cells" == "$our_cells" ]] || same="  CELL COUNTS DIFFER"
  printf '%-28s %5s %5s %12.4f %12.4f %8s  %s / %s, %s%s\n' "$(basename "$log")" "$res" "$range" \
    "$best_ref" "$best_ours" "$ratio" "$ref_cells" "$our_cells" "$(uptime | sed 's/.*load average: //')" "$same"
done
