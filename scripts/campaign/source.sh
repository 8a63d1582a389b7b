#!/bin/bash
# #41's sources: one 100K-step cartpole-balance run of METHOD (float32, the cpu preset, seed 1),
# stopping itself with a snapshot at STOP_AT (exit 75); the same command run again continues it
# (--resume) or says it is done. Run from anywhere; CAMPAIGN holds src/ and runs/.
#
# usage: source.sh METHOD STOP_AT [THREADS]
#   METHOD   curl, sac-ae, ...: runs/cartpole-balance-METHOD-fp32/
#   STOP_AT  a clock time for date -d (e.g. 23:35), at least 20 min before the slot ends
#   THREADS  torch's threads, default 1 (2 where the run has the machine to itself)
set -u
. "$(dirname "$0")/lib.sh"
[ $# -ge 2 ] || { sed -n 6,9p "$0"; exit 2; }
method=$1; stop_at=$2; threads=${3:-1}
cd "${CAMPAIGN:-/work/campaign}" || exit 2
run=runs/cartpole-balance-$method-fp32
end=$(stop_time "$stop_at") || exit 2
left=$(( end - $(date +%s) ))
[ "$left" -gt 300 ] || { echo "less than 5 min left to $stop_at, not started"; exit 1; }
if finished "$run"; then echo "$run: done already"; exit 0; fi
if [ -f "$run/snapshot.pt" ]; then
  what=(--run-dir "$run" --resume)
else
  what=(--task cartpole-balance --method "$method" --preset cpu --seed 1 --run-dir "$run")
fi
echo "== $(date -u +%H:%M:%S) $run, $threads thread(s), --time-limit ${left}s"
OMP_NUM_THREADS=$threads MUJOCO_GL=egl nice -n 10 src/.venv/bin/cody train "${what[@]}" --time-limit "${left}s"
rc=$?
echo "== $(date -u +%H:%M:%S) $run: exit $rc"
exit $rc
