#!/usr/bin/env bash
# Smoke test of the local Slurm cluster (scripts/slurm-local.sh start) before
# the real integration tests: job arrays, afterok chains, a failing link that
# stops its chain, and `scontrol requeue` of a running job. Plain shell jobs
# only; every wait shares one deadline (ITERFX_SLURM_SMOKE_TIMEOUT, default
# 60 s). Exits non-zero if anything is off.
set -euo pipefail

HERE="$(cd "$(dirname "$0")" && pwd)"
if [ -z "${SLURM_CONF:-}" ]; then eval "$("$HERE/slurm-local.sh" env)"; fi
DEADLINE=$((SECONDS + ${ITERFX_SLURM_SMOKE_TIMEOUT:-60}))
W="$(mktemp -d /tmp/iterfx-slurm-smoke.XXXXXX)"
PASSED=0
FAILED=0

cleanup() {
  # shellcheck disable=SC2046
  if [ -s "$W/jobs" ]; then scancel $(cat "$W/jobs") 2>/dev/null || true; fi
  rm -rf "$W"
}
trap cleanup EXIT

fail() {
  echo "smoke: FAIL: $*" >&2
  squeue -o '%i %T %r %E' >&2 || true
  for f in "$W"/*.out; do [ -s "$f" ] && { echo "--- $f" >&2; cat "$f" >&2; }; done
  FAILED=$((FAILED + 1))
  echo "slurm-smoke: $PASSED passed, $FAILED failed"
  exit 1
}
pass() { echo "smoke: ok: $*"; PASSED=$((PASSED + 1)); }

# sbatch wrapper: prints the job id and records it (in a file: this runs in a
# command substitution) so that cleanup can cancel leftovers.
submit() {
  local id
  id="$(sbatch --parsable -o "$W/%j.out" "$@")" || fail "sbatch $*"
  id="${id%%;*}"
  echo "$id" >>"$W/jobs"
  echo "$id"
}

# Wait until none of the given jobs is pending/running/completing.
wait_gone() {
  while [ -n "$(squeue -h -j "$(IFS=,; echo "$*")" -o %i 2>/dev/null)" ]; do
    [ "$SECONDS" -lt "$DEADLINE" ] || fail "timeout waiting for jobs $*"
    sleep 0.5
  done
}

# Wait until the job's state/reason (JobState=..., Reason=...) matches a regex.
wait_show() {
  local id="$1" re="$2"
  until scontrol show job "$id" 2>/dev/null | grep -Eq "$re"; do
    [ "$SECONDS" -lt "$DEADLINE" ] || fail "timeout: job $id never matched '$re'"
    sleep 0.5
  done
}

case "$(sinfo -h -o %T 2>/dev/null | head -n1)" in
  idle | mixed | allocated | completing) ;;
  *) fail "cluster not up (sinfo -h -o %T: '$(sinfo -h -o %T 2>&1 | head -n1)')" ;;
esac

# 1. Array: 8 tasks, each writes a file named by its SLURM_ARRAY_TASK_ID.
mkdir -p "$W/array"
arr="$(submit --array=0-7 --wrap "echo \$SLURM_ARRAY_TASK_ID > $W/array/task_\$SLURM_ARRAY_TASK_ID")"
wait_gone "$arr"
for i in 0 1 2 3 4 5 6 7; do
  [ "$(cat "$W/array/task_$i" 2>/dev/null)" = "$i" ] || fail "array task $i wrote no/invalid file"
done
[ "$(find "$W/array" -type f | wc -l)" -eq 8 ] || fail "array: expected exactly 8 files"
pass "array 0-7 wrote 8 files"

# 2. afterok chain of 4 jobs appending their index, in order.
prev=""
for i in 0 1 2 3; do
  prev="$(submit ${prev:+--dependency=afterok:$prev} --wrap "printf '%s ' $i >> $W/chain")"
done
wait_gone "$prev"
[ "$(cat "$W/chain" 2>/dev/null)" = "0 1 2 3 " ] || fail "chain: got '$(cat "$W/chain" 2>/dev/null)'"
pass "afterok chain ran 0 1 2 3 in order"

# 3. A failing link (exit 1) stops an afterok chain: the dependent is never run.
bad="$(submit --wrap 'exit 1')"
dep="$(submit --dependency=afterok:"$bad" --wrap "touch $W/must-not-run")"
wait_show "$bad" 'JobState=FAILED'
wait_show "$dep" 'Reason=DependencyNeverSatisfied'
[ ! -e "$W/must-not-run" ] || fail "dependent of a failed job ran"
scancel "$dep"
pass "exit 1 stops the afterok chain (dependent: DependencyNeverSatisfied)"

# 4. Requeue a running job: it is killed, runs again from the start (restart
# count 1), and then its afterok dependent runs. The first run sleeps long, so
# only a requeue lets it finish in time.
x="$(submit --requeue --wrap "echo start \${SLURM_RESTART_COUNT:-0} >> $W/x.log
  if [ \${SLURM_RESTART_COUNT:-0} -eq 0 ]; then sleep 300; fi
  echo end \${SLURM_RESTART_COUNT:-0} >> $W/x.log")"
y="$(submit --dependency=afterok:"$x" --wrap "echo y >> $W/x.log")"
wait_show "$x" 'JobState=RUNNING'
until [ -s "$W/x.log" ]; do
  [ "$SECONDS" -lt "$DEADLINE" ] || fail "requeue: first run never started"
  sleep 0.2
done
scontrol requeue "$x" || fail "scontrol requeue $x"
wait_gone "$x" "$y"
expected="$(printf 'start 0\nstart 1\nend 1\ny')"
[ "$(cat "$W/x.log")" = "$expected" ] || fail "requeue: log was '$(cat "$W/x.log")'"
scontrol show job "$x" | grep -q 'Restarts=1' || fail "requeue: Restarts != 1"
pass "scontrol requeue reran the job from the start, then its dependent ran"

echo "slurm-smoke: $PASSED passed, $FAILED failed (${SECONDS}s)"
