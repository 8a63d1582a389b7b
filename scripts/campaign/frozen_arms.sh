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
# a seed is done when its last evaluation is at its budget (transfer.json is written at the start)
run_of() { echo "runs/transfer-$arm/seed$1/transfer"; }
train() {
  OMP_NUM_THREADS=1 MUJOCO_GL=egl nice -n 10 src/.venv/bin/cody transfer --src cartpole-balance \
    --dst cartpole-swingup --ckpt "$source" --preset cpu --baseline none --seed "$1" "${amp[@]}" \
    --run-dir "runs/transfer-$arm" --time-limit "$2s" --resume --no-progress
}
# shellcheck disable=SC2086  # the seeds are words
each_seed "$end" run_of train $seeds
