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
