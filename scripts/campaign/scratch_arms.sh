#!/bin/bash
# #41's from-scratch arms: METHOD learns cartpole-swingup from pixels, in bfloat16 and the cpu
# preset as seeds 1-3 were (docs/results/transfer-cartpole/scratch-*/seed1/config.json), seeds
# one after another; each seed stops itself with a snapshot at STOP_AT (exit 75), and the same
# command run again continues it (--resume). Run from anywhere; CAMPAIGN holds src/ and runs/.
#
# usage: scratch_arms.sh METHOD STOP_AT [SEED...]
#   METHOD   cody or pixel-sac: runs/scratch-METHOD/seed<N>/
#   STOP_AT  a clock time for date -d (e.g. 22:05), at least 20 min before the slot ends
#   SEED     default: 4 5
set -u
. "$(dirname "$0")/lib.sh"
[ $# -ge 2 ] || { sed -n 7,10p "$0"; exit 2; }
method=$1; stop_at=$2; shift 2
seeds=${*:-4 5}
cd "${CAMPAIGN:-/work/campaign}" || exit 2
end=$(stop_time "$stop_at") || exit 2
run_of() { echo "runs/scratch-$method/seed$1"; }
train() {
  local run what
  run=$(run_of "$1")
  if [ -f "$run/snapshot.pt" ]; then
    what=(--run-dir "$run" --resume)
  else
    what=(--task cartpole-swingup --method "$method" --preset cpu --amp --seed "$1" --run-dir "$run")
  fi
  OMP_NUM_THREADS=1 MUJOCO_GL=egl nice -n 10 src/.venv/bin/cody train "${what[@]}" --time-limit "$2s" --no-progress
}
# shellcheck disable=SC2086  # the seeds are words
each_seed "$end" run_of train $seeds
