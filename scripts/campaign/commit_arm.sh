#!/bin/bash
# Copy a finished frozen arm's small files (config.json, run_info.json, train.csv, eval.csv,
# source.json) into the checkout's docs/results/transfer-cartpole/frozen-ARM/seed<N>/ and commit.
#
# usage: commit_arm.sh ARM SEED   (from the checkout's root; CAMPAIGN holds runs/)
set -eu
. "$(dirname "$0")/lib.sh"
[ $# -eq 2 ] || { sed -n 5p "$0"; exit 2; }
arm=$1; s=$2
run=${CAMPAIGN:-/work/campaign}/runs/transfer-$arm/seed$s
dst=docs/results/transfer-cartpole/frozen-$arm/seed$s
[ -f "$run/transfer/eval.csv" ] || { echo "$run: no transfer/eval.csv"; exit 1; }
finished "$run/transfer" || { echo "$run: last evaluation at step $(last_step "$run/transfer"), not $(budget "$run/transfer")"; exit 1; }
mkdir -p "$dst/transfer"
for f in config.json run_info.json train.csv eval.csv source.json; do cp "$run/transfer/$f" "$dst/transfer/"; done
git add "$dst"
ret=$(tail -n 1 "$run/transfer/eval.csv" | cut -d, -f2)
git commit -q -m "#41: frozen $arm -> cartpole-swingup, seed $s, $(budget "$run/transfer") env steps (last evaluation ${ret%%.*})" -- "$dst"
git log --oneline -1
