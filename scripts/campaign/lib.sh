# Shared by the campaign scripts (sourced, not run). RUN is a run folder (config.json, eval.csv).

# the env step of RUN's last evaluation (empty without an eval.csv)
last_step() { [ -f "$1/eval.csv" ] && tail -n 1 "$1/eval.csv" | cut -d, -f1; }

# RUN's budget: its config's steps
budget() { python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["steps"])' "$1/config.json"; }

# true when RUN's last evaluation is at its budget
finished() { [ -f "$1/eval.csv" ] && [ "$(last_step "$1")" = "$(budget "$1")" ]; }

# the clock time STOP_AT (for date -d) in seconds since the epoch; one earlier than now is tomorrow's
stop_time() {
  local end
  end=$(date -d "$1" +%s) || return 2
  [ "$end" -gt "$(date +%s)" ] || end=$(( end + 86400 ))   # a slot that passes midnight
  echo "$end"
}

# each_seed END RUN_OF TRAIN SEED...: the seeds one after another. A seed whose run folder
# ($(RUN_OF SEED)) is finished is skipped; with 5 min or less left to END the loop stops; else
# TRAIN SEED LEFT_S trains it, and a nonzero exit (75: stopped by the time limit, with a snapshot
# that the same command continues next time; anything else: see its output) ends the loop
each_seed() {
  local end=$1 run_of=$2 train=$3 s left rc
  shift 3
  for s in "$@"; do
    if finished "$("$run_of" "$s")"; then echo "seed $s: done already"; continue; fi
    left=$(( end - $(date +%s) ))
    if [ "$left" -le 300 ]; then echo "seed $s: less than 5 min left, not started"; break; fi
    echo "== $(date -u +%H:%M:%S) seed $s, --time-limit ${left}s"
    "$train" "$s" "$left"
    rc=$?
    echo "== $(date -u +%H:%M:%S) seed $s: exit $rc"
    [ $rc -eq 0 ] || break
  done
}
