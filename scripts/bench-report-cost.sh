#!/usr/bin/env bash
# Per-frame cost of the run report over a long run: a cheap 2D smoke scene
# of N frames whose work per frame is constant (no sources: the same bases, no particles), so
# any growth of the per-frame cost is the frame loop's (report, checkpoint, outputs). Prints, for each binary given, the wall time of the whole run; for binaries
# whose report log has `elapsed_s` (the frame loop of src/pipeline/run.rs), the median
# seconds per frame in the first and the last 10 % of the frames.
#   scripts/bench-report-cost.sh N BINARY [BINARY...]
set -euo pipefail
n=${1:?frames}; shift
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cat >"$tmp/scene.json" <<JSON
{"dimension": 2, "domain": {"min": [0, 0], "max": [1, 1]}, "dt": 0.02, "frames": $n,
 "layers": {"levels": 1}, "coverage": {"strategy": "regular"}, "forces": {"buoyancy": 0.01},
 "sources": []}
JSON
for bin in "$@"; do
  out="$tmp/out"; rm -rf "$out"
  start=$(date +%s.%N)
  "$bin" -q smoke --scene "$tmp/scene.json" -o "$out" --threads 1
  end=$(date +%s.%N)
  python3 - "$bin" "$n" "$start" "$end" "$out" <<'PY'
import json, os, statistics, sys
b, n, t0, t1, out = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), sys.argv[5]
line = f"{b}: {n} frames, wall {t1 - t0:.2f} s ({(t1 - t0) / n * 1e3:.2f} ms/frame)"
log = os.path.join(out, "report.jsonl")
if os.path.exists(log):
    el = [json.loads(l)["elapsed_s"] for l in open(log) if '"elapsed_s"' in l]
    d = [b - a for a, b in zip(el, el[1:])]
    k = max(1, len(d) // 10)
    first, last = d[:k], d[-k:]
    q = lambda v: f"median {statistics.median(v) * 1e3:.3f} ms (p10 {sorted(v)[len(v) // 10] * 1e3:.3f}, p90 {sorted(v)[9 * len(v) // 10] * 1e3:.3f})"
    line += f"; per frame, first 10 %: {q(first)}; last 10 %: {q(last)}"
print(line)
PY
done
