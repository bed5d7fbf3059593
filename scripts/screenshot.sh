#!/usr/bin/env bash
# Runs the real station window under Xvfb, takes a screenshot of the whole screen and checks that
# it shows a map (enough red and green belief pixels), not a blank or black window.
#
# Usage: scripts/screenshot.sh BINARY OUT.png [SECONDS] [-- STATION ARGS...]
#   BINARY   the rescue-station executable
#   OUT.png  where the screenshot goes
#   SECONDS  how long the station runs before the shot (default 8)
#
# Needs Xvfb and ImageMagick (`import`, `convert`); Debian: xvfb xauth imagemagick, plus
# mesa-vulkan-drivers libvulkan1 for wgpu on the CPU. Exits 0 when the shot shows a map, 1 when
# it does not, 2 when something is missing. The station's data dir and XDG runtime dir are fresh
# temporary directories, so no autosave of the operator is touched.
set -euo pipefail

if [ $# -lt 2 ]; then
  sed -n '2,13p' "$0" >&2
  exit 2
fi
bin=$1
out=$2
secs=${3:-8}
shift 2
if [ $# -gt 0 ]; then shift; fi
if [ "${1:-}" = "--" ]; then shift; fi

for tool in Xvfb import convert; do
  if ! command -v "$tool" >/dev/null 2>&1; then
    echo "screenshot.sh: $tool is not installed" >&2
    exit 2
  fi
done

# A display number nobody uses.
display=""
for n in $(seq 71 99); do
  if [ ! -e "/tmp/.X$n-lock" ] && [ ! -e "/tmp/.X11-unix/X$n" ]; then
    display=$n
    break
  fi
done
if [ -z "$display" ]; then
  echo "screenshot.sh: no free X display number in 71..99" >&2
  exit 2
fi

work=$(mktemp -d)
chmod 700 "$work"
xvfb_pid=""
app_pid=""
cleanup() {
  if [ -n "$app_pid" ]; then kill "$app_pid" 2>/dev/null || true; wait "$app_pid" 2>/dev/null || true; fi
  if [ -n "$xvfb_pid" ]; then kill "$xvfb_pid" 2>/dev/null || true; wait "$xvfb_pid" 2>/dev/null || true; fi
  rm -rf "$work"
}
trap cleanup EXIT

Xvfb ":$display" -screen 0 1400x900x24 -nolisten tcp >"$work/xvfb.log" 2>&1 &
xvfb_pid=$!
for _ in $(seq 1 50); do
  [ -e "/tmp/.X11-unix/X$display" ] && break
  sleep 0.1
done
if [ ! -e "/tmp/.X11-unix/X$display" ]; then
  echo "screenshot.sh: Xvfb did not start:" >&2
  cat "$work/xvfb.log" >&2
  exit 2
fi

mkdir -p "$work/runtime" "$work/data" "$work/config"
chmod 700 "$work/runtime"
DISPLAY=":$display" XDG_RUNTIME_DIR="$work/runtime" RESCUE_STATION_DATA_DIR="$work/data" \
  RESCUE_STATION_CONFIG_DIR="$work/config" \
  WGPU_BACKEND="${WGPU_BACKEND:-vulkan}" "$bin" "$@" >"$work/app.log" 2>&1 &
app_pid=$!
sleep "$secs"
if ! kill -0 "$app_pid" 2>/dev/null; then
  echo "screenshot.sh: the station exited early:" >&2
  cat "$work/app.log" >&2
  app_pid=""
  exit 1
fi
DISPLAY=":$display" import -window root "$out"

# Count saturated red (occupied) and green (free) pixels of the seed shading.
# Histogram lines look like "   582878: (0,0,0) #000000 black".
counts=$(convert "$out" -format %c histogram:info:- \
  | sed -E 's/^ *([0-9]+): *\( *([0-9.]+), *([0-9.]+), *([0-9.]+).*/\1 \2 \3 \4/' \
  | awk '
    NF == 4 {
      n = $1 + 0; r = $2 + 0; g = $3 + 0; b = $4 + 0
      if (r > 120 && g < 60 && b < 60) red += n
      if (g > 60 && r < 40 && b < 40) green += n
    }
    END { printf "%d %d\n", red, green }')
red=${counts% *}
green=${counts#* }
echo "screenshot.sh: $out: $red red (occupied) and $green green (free) pixels"
if [ "$red" -lt 30 ] || [ "$green" -lt 300 ]; then
  echo "screenshot.sh: the screenshot shows no map" >&2
  sed -n '1,40p' "$work/app.log" >&2
  exit 1
fi
