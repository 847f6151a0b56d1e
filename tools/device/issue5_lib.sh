# Sourced by the issue-5 device scripts after clock.sh (which defines stage and START), with RO set to the
# carried random-obs file: episode NAME [PARTS [CAP]] runs one timing.py host episode (PARTS, default
# ea_split; CAP seconds, default 90) into /tmp/ep_NAME, under `taskset -c $PIN` when PIN is set and with
# $EXTRA's flags, copies its episode_timing.json to $OUT/episode_timing_NAME.json and prints its table row.
episode() {
  local pre=(); [ -n "${PIN:-}" ] && pre=(taskset -c "$PIN")
  rm -rf /tmp/ep_$1  # a skipped stage must not pass on an older run's files
  stage ${3:-90} ${pre[@]+"${pre[@]}"} python3 experiments/timing.py --delta ${DELTA:-0.92061} --chunk 20 --random-obs $RO \
    --conv-impl auto ${EXTRA:-} --parts ${2:-ea_split} --out /tmp/ep_$1 > /tmp/logs/ep_$1.log 2>&1
  echo "episode $1 rc=$? at $(( $(date +%s) - START )) s"
  cp /tmp/ep_$1/episode_timing.json "$OUT/episode_timing_$1.json" 2>/dev/null; grep "^|" /tmp/ep_$1/timing.md 2>/dev/null
}
