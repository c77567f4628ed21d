#!/usr/bin/env bash
# make demo's last step: `microdisp calibrate` (two stages) against the GCS twin controller,
# through PI's own client (PIPython), on loopback. The controller is stopped by its process id.
set -euo pipefail
VENV=${VENV:-.venv}
out=reports/demo-calibrate
rm -rf "$out" "$out-request" "$out-request.truth.json"
"$VENV/bin/microdisp" simulate "$out-request" --scenario planning --seed 7 >/dev/null
mkdir -p "$out"
"$VENV/bin/python" -m pipelines.acquisition --scenario planning --seed 7 \
    --port-file "$out/controller.port" >"$out/controller.log" 2>&1 &
controller=$!
trap 'kill "$controller" 2>/dev/null || true' EXIT
for _ in $(seq 100); do [ -s "$out/controller.port" ] && break; sleep 0.1; done
port=$(cat "$out/controller.port")
"$VENV/bin/microdisp" calibrate "$out-request" --hexapod "127.0.0.1:$port" --daq twin \
    --out "$out" --poses 300 --max-tilt-deg 3 --settle-ms 0
