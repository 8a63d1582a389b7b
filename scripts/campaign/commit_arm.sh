#!/bin/bash
# Copy a finished arm's small files (config.json, run_info.json, train.csv, eval.csv; a frozen
# arm's source.json too) into the checkout's docs/results/transfer-cartpole/ and commit: a frozen
# arm from runs/transfer-ARM/seed<N>/transfer/ into frozen-ARM/seed<N>/transfer/, a from-scratch
# one (ARM scratch-cody, scratch-pixel-sac) from runs/ARM/seed<N>/ into ARM/seed<N>/.
#
# usage: commit_arm.sh ARM SEED   (from the checkout's root; CAMPAIGN holds runs/)
set -eu
. "$(dirname "$0")/lib.sh"
[ $# -eq 2 ] || { sed -n 7p "$0"; exit 2; }
arm=$1; s=$2
files=(config.json run_info.json train.csv eval.csv)
case $arm in
  scratch-*) run=${CAMPAIGN:-/work/campaign}/runs/$arm/seed$s
             dst=docs/results/transfer-cartpole/$arm/seed$s; what="${arm#scratch-} from scratch" ;;
  *) run=${CAMPAIGN:-/work/campaign}/runs/transfer-$arm/seed$s/transfer
     dst=docs/results/transfer-cartpole/frozen-$arm/seed$s/transfer; what="frozen $arm"; files+=(source.json) ;;
esac
[ -f "$run/eval.csv" ] || { echo "$run: no eval.csv"; exit 1; }
finished "$run" || { echo "$run: last evaluation at step $(last_step "$run"), not $(budget "$run")"; exit 1; }
mkdir -p "$dst"
for f in "${files[@]}"; do cp "$run/$f" "$dst/"; done
git add "$dst"
ret=$(tail -n 1 "$run/eval.csv" | cut -d, -f2)
git commit -q -m "#41: $what -> cartpole-swingup, seed $s, $(budget "$run") env steps (last evaluation ${ret%%.*})" -- "$dst"
git log --oneline -1
