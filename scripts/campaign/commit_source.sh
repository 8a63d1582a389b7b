#!/bin/bash
# Copy a finished source's six files (encoder.pt, policy.pt, config.json, run_info.json, eval.csv,
# train.csv) into the checkout's checkpoints/campaign/cartpole-balance-METHOD-fp32/ and commit;
# shipping it as checkpoints/<name>/ is a step of its own (docs/results/campaign.md).
#
# usage: commit_source.sh METHOD   (from the checkout's root; CAMPAIGN holds runs/)
set -eu
. "$(dirname "$0")/lib.sh"
[ $# -eq 1 ] || { sed -n 6p "$0"; exit 2; }
name=cartpole-balance-$1-fp32
run=${CAMPAIGN:-/work/campaign}/runs/$name
dst=checkpoints/campaign/$name
[ -f "$run/eval.csv" ] || { echo "$run: no eval.csv"; exit 1; }
finished "$run" || { echo "$run: last evaluation at step $(last_step "$run"), not $(budget "$run")"; exit 1; }
mkdir -p "$dst"
for f in encoder.pt policy.pt config.json run_info.json eval.csv train.csv; do cp "$run/$f" "$dst/"; done
git add "$dst"
ret=$(tail -n 1 "$run/eval.csv" | cut -d, -f2)
git commit -q -m "#41: the float32 $1 source (cartpole-balance, --preset cpu, seed 1), $(budget "$run") env steps (last evaluation ${ret%%.*})" -- "$dst"
git log --oneline -1
