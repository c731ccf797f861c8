#!/usr/bin/env bash
# The "In full runs" table of docs/BENCHMARKS.md (smoke transport methods): runs
# configs/smoke-2d-obstacle.json for 24 frames with a converged projection, at 2 substeps with
# each transport method and at 8 substeps with `accurate` (the reference), and prints the
# relative L² velocity error (--velocity-grid 32) at frames 6, 12 and 24.
# Usage: scripts/transport_full_runs.sh [BIN] (default target/release/iterfx); needs python3
# with numpy.
set -euo pipefail
B=${1:-target/release/iterfx}
D=$(mktemp -d)
python3 - "$D" <<'PY'
import json, sys
d = sys.argv[1]
s = json.load(open('configs/smoke-2d-obstacle.json'))
s['frames'] = 24
s['gauss_seidel'] = {'solver': 'cg', 'sweeps': 400, 'tol': 1e-9, 'residual_every': 0}
for name, tr, sub in [('linear', 'linear', 2), ('trig', 'trig', 2), ('accurate', 'accurate', 2), ('ref', 'accurate', 8)]:
    t = dict(s, transport=tr, substeps=sub)
    json.dump(t, open(f'{d}/{name}.json', 'w'))
PY
for n in linear trig accurate ref; do
  "$B" -q smoke --scene "$D/$n.json" -o "$D/out-$n" --velocity-grid 32 --threads 1
done
python3 - "$D" <<'PY'
import numpy as np, sys, json
d = sys.argv[1]
def vtk(p):
    b = open(p, 'rb').read()
    key = b'VECTORS velocity float\n'
    i = b.index(key) + len(key)
    dims = [int(x) for x in b[:i].decode().split('DIMENSIONS')[1].split('\n')[0].split()]
    return np.frombuffer(b[i:i + 12 * int(np.prod(dims))], dtype='>f4').astype(float)
for n in ['linear', 'trig', 'accurate']:
    e = [np.linalg.norm(vtk(f'{d}/out-{n}/velocity_{f:04}.vtk') - vtk(f'{d}/out-ref/velocity_{f:04}.vtk'))
         / np.linalg.norm(vtk(f'{d}/out-ref/velocity_{f:04}.vtk')) for f in (6, 12, 24)]
    r = json.load(open(f'{d}/out-{n}/report.json'))['frames']
    t = sum(x['simulate_s'] for x in r)
    ba = sum(x['times']['basis_advection'] for x in r)
    print(f"{n}: velocity error f6/f12/f24 = {' / '.join(f'{100 * x:.1f} %' for x in e)}; run {t:.1f} s, basis adv. {ba:.2f} s")
PY
rm -rf "$D"
