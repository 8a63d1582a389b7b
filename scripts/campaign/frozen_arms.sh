#!/bin/bash
# #41's frozen arms: a source encoder, frozen, learns cartpole-swingup (float32, the cpu preset),
# seeds one after another; each seed stops itself with a snapshot at STOP_AT (exit 75), and the
# same command run again continues it (--resume). Run from anywhere; CAMPAIGN holds src/ and runs/.
#
# usage: frozen_arms.sh ARM SOURCE STOP_AT [SEED...]
#   ARM      the arm's name: runs/transfer-ARM/seed<N>/ (e.g. curl-fp32)
#   SOURCE   the source run folder, relative to CAMPAIGN (e.g. src/checkpoints/cartpole-balance-curl)
#   STOP_AT  a clock time for date -d (e.g. 22:05), at least 20 min before the slot ends
#   SEED     default: 1 2 3
# AMP=1 in the environment trains the arm in bfloat16 (--amp), as the first arms were (run 6)
set -u
. "$(dirname "$0")/lib.sh"
[ $# -ge 3 ] || { sed -n 6,11p "$0"; exit 2; }
arm=$1; source=$2; stop_at=$3; shift 3
seeds=${*:-1 2 3}
amp=(); [ "${AMP:-0}" = 1 ] && amp=(--amp)
cd "${CAMPAIGN:-/work/campaign}" || exit 2
[ -f "$source/encoder.pt" ] || { echo "no encoder.pt in $source"; exit 2; }
end=$(stop_time "$stop_at") || exit 2
for s in $seeds; do
  # a seed is done when its last evaluation is at its budget (transfer.json is written at the start)
  if finished "runs/transfer-$arm/seed$s/transfer"; then echo "seed $s: done already"; continue; fi
  left=$(( end - $(date +%s) ))
  if [ "$left" -le 300 ]; then echo "seed $s: less than 5 min left, not started"; break; fi
  echo "== $(date -u +%H:%M:%S) seed $s, --time-limit ${left}s"
  OMP_NUM_THREADS=1 MUJOCO_GL=egl nice -n 10 src/.venv/bin/cody transfer --src cartpole-balance \
    --dst cartpole-swingup --ckpt "$source" --preset cpu --baseline none --seed "$s" "${amp[@]}" \
    --run-dir "runs/transfer-$arm" --time-limit "${left}s" --resume --no-progress
  rc=$?
  echo "== $(date -u +%H:%M:%S) seed $s: exit $rc"
  [ $rc -eq 0 ] || break   # 75: stopped by the time limit (a snapshot); anything else: see above
done
