#!/usr/bin/env bash
# Issue 13's drift-added Intel check over many drift seeds, so that a change to `graph` is judged
# on runs it was not tuned on.
#
#   scripts/drift-check.sh [--seeds "5 6 ... 16"] [--binary PATH] [--scan-match-config FILE]
#                          [--little] [--recast] [--jobs 2]
#
# For each seed: `rescue-station drift` adds the issue's drift (10 % noise, 3 % turn scale) to the
# corrected Intel log (`--little`: 0.1 % noise and no scale error instead), `map --pose-correction
# graph` maps it, and `eval-relations` scores the trajectory on the nearby pairs (target ≤ 0.03 m)
# and on 1000 random far-apart pairs (target ≤ 0.10 m), and the drifted odometry the same way.
# `--recast`: the scans are cast again from the corrected poses through the log's own map
# (`drift --recast`), so that the truth is exact and the score is the method's alone, not the
# reference's disagreement with its scans (docs/scan-matching.md).
# Prints one line per seed, then the means.
# The drifted logs are kept in target/drift-check (a seed gives the same log everywhere).
#
# Seeds 1-4 are the runs the settings were chosen on (docs/scan-matching.md); the default, 5-16,
# are not. Two changes compare only on the same seeds: the per-seed far-pair error moves by a few
# centimetres whatever is changed, so a difference of the means below about 0.02 m is noise.
#
# Skips (exit 0) with a message when ../shared/data (or $RESCUE_SHARED/data) is missing.
set -euo pipefail

repo="$(cd "$(dirname "$0")/.." && pwd)"
shared="${RESCUE_SHARED:-$repo/../shared}"
work="$repo/target/drift-check"
seeds="5 6 7 8 9 10 11 12 13 14 15 16"
binary=""
config=""
little=0
recast=0
jobs=2

while [[ $# -gt 0 ]]; do
  case "$1" in
    --seeds) seeds="$2"; shift 2 ;;
    --binary) binary="$2"; shift 2 ;;
    --scan-match-config) config="$2"; shift 2 ;;
    --little) little=1; shift ;;
    --recast) recast=1; shift ;;
    --jobs) jobs="$2"; shift 2 ;;
    -h|--help) sed -n '2,22p' "$0"; exit 0 ;;
    *) echo "unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done

log="$shared/data/intel-research-lab/intel-corrected.log.gz"
[[ -f "$log" ]] || { echo "SKIPPED drift-check: $log not found"; exit 0; }
command -v python3 >/dev/null 2>&1 || { echo "SKIPPED drift-check: python3 not found"; exit 0; }
if [[ -z "$binary" ]]; then
  echo "building the project: cargo build --release --bin rescue-station"
  (cd "$repo" && cargo build --release --bin rescue-station --quiet)
  binary="$repo/target/release/rescue-station"
fi
mkdir -p "$work"
kind="issue"
[[ $little -eq 1 ]] && kind="little"
[[ $recast -eq 1 ]] && kind="recast-$kind"
run_id="$$"

one() {
  local seed="$1"
  local base="$work/$kind-$seed"
  local drift_args=() map_args=()
  if [[ "$kind" == *little ]]; then
    drift_args=(--translation-noise 0.001 --rotation-noise 0.001 --rotation-scale-error 0)
  fi
  [[ "$kind" == recast-* ]] && drift_args+=(--recast)
  [[ -n "$config" ]] && map_args=(--scan-match-config "$config")
  if [[ ! -f "$base.clf" ]]; then
    "$binary" drift "$log" --out "$base.clf.part" --near-relations "$base.near" \
      --far-relations "$base.far" --seed "$seed" "${drift_args[@]}" >"$base.log" 2>&1 \
      || { cat "$base.log" >&2; return 1; }
    mv "$base.clf.part" "$base.clf"
  fi
  local poses="$work/$kind-$seed.$run_id.poses"
  "$binary" map "$base.clf" --resolution 0.05 --pose-correction graph "${map_args[@]}" \
    --poses-out "$poses" >"$poses.log" 2>&1 || { cat "$poses.log" >&2; return 1; }
  # The odometry: the drifted log's own poses.
  if [[ ! -f "$base.odometry" ]]; then
    "$binary" map "$base.clf" --resolution 0.05 --poses-out "$base.odometry.part" >/dev/null 2>&1
    mv "$base.odometry.part" "$base.odometry"
  fi
  local p
  for p in "$poses" "$base.odometry"; do
    "$binary" eval-relations "$p" "$base.near" --json "$p.near.json" >/dev/null
    "$binary" eval-relations "$p" "$base.far" --json "$p.far.json" >/dev/null
  done
  python3 - "$seed" "$poses" "$base.odometry" <<'PY'
import json, sys
seed, graph, odometry = sys.argv[1:4]
mean = lambda f: json.load(open(f))["translation_m"]["mean"]
print(seed, *(f"{mean(p + s):.4f}" for p in (graph, odometry) for s in (".near.json", ".far.json")))
PY
  rm -f "$poses" "$poses.log" "$poses.near.json" "$poses.far.json"
}
export -f one
export binary log work kind run_id config

echo "drift: $kind; seeds: $seeds; binary: $binary${config:+; config: $config}"
results="$(printf '%s\n' $seeds | xargs -P "$jobs" -I{} bash -c 'one {}' | sort -n)"
echo "seed  graph near (m)  far (m)   odometry near (m)  far (m)"
python3 - "$results" <<'EOF'
import sys
rows = [l.split() for l in sys.argv[1].splitlines() if l.strip()]
for s, n, f, on, of in rows:
    print(f"{s:>4}  {n:>14}  {f:>7}   {on:>17}  {of:>7}")
near = [float(r[1]) for r in rows]
far = [float(r[2]) for r in rows]
odo_near = [float(r[3]) for r in rows]
odo_far = [float(r[4]) for r in rows]
if rows:
    print(f"near pairs: mean {sum(near)/len(near):.4f} m, max {max(near):.4f} m, "
          f"{sum(n <= 0.03 for n in near)} of {len(near)} runs <= 0.03 m")
    print(f"far pairs:  mean {sum(far)/len(far):.4f} m, {min(far):.4f}-{max(far):.4f} m, "
          f"{sum(f <= 0.10 for f in far)} of {len(far)} runs <= 0.10 m")
    print(f"odometry:   near mean {sum(odo_near)/len(rows):.4f} m, far mean {sum(odo_far)/len(rows):.4f} m; "
          f"graph worse than it in {sum(n > o for n, o in zip(near, odo_near))} (near) and "
          f"{sum(f > o for f, o in zip(far, odo_far))} (far) of {len(rows)} runs")
EOF
