# Sourced by the Table I device scripts after clock.sh: grid ENV DS DD ENS CAP [ARGS...] runs
# experiments/evaluate_grid.py (thresholds GRID_NLL or, for an ensemble file named *mse*, GRID_MSE; V
# validation and R reported episodes per threshold, default 30 / 50 (10 / 50 until session 70); sampler sizes CHUNKS) cut to
# min(CAP, what is left), with XLA_PYTHON_CLIENT_MEM_FRACTION=GFRAC so that several run side by side on
# one GPU; its log in /tmp/logs/grid_ENV-DS_HEAD.log, its folder /tmp/grid/ENV-DS_HEAD, its table
# appended to /tmp/summary.md (every table: ARGS may hold --target-returns, one table per target). GTAG (e.g. the tag of a tagged training run) makes those ENV-DS_GTAG_HEAD.
GRID_NLL=${GRID_NLL:-0.01 0.02 0.05 0.1 0.2 0.5}
GRID_MSE=${GRID_MSE:-0.002 0.005 0.01 0.02 0.05 0.1}
CHUNKS=${CHUNKS:-0.125 0.5 1}
grid() {
  local env=$1 ds=$2 dd=$3 ens=$4 cap=$5; shift 5
  local head=nll thresholds=$GRID_NLL t0=$(date +%s) rc
  case "$ens" in *mse*) head=mse; thresholds=$GRID_MSE ;; esac
  local n=$env-$ds${GTAG:+_$GTAG}; local dir=/tmp/grid/${n}_$head log=/tmp/logs/grid_${n}_$head.log
  [ -f "$dd" ] && [ -f "$ens" ] || { echo "grid $env-$ds: missing $dd or $ens, skipped" | tee -a /tmp/summary.md; return 1; }
  XLA_PYTHON_CLIENT_MEM_FRACTION=${GFRAC:-0.2} stage "$cap" python3 experiments/evaluate_grid.py --env "$env" --dataset-name "$ds" \
    --diffuser "$dd" --ensemble "$ens" --grid $thresholds --validation-episodes ${V:-30} --episodes ${R:-50} \
    --chunk-fractions $CHUNKS --no-progress --out "$dir" "$@" > "$log" 2>&1
  rc=$?
  { echo "### grid $n $head rc=$rc in $(( $(date +%s) - t0 )) s (ended at $(( $(date +%s) - START )) s)"
    if [ $rc = 0 ]; then grep -v -i warp "$log" | sed -n '/in one batch/,$p'; else grep -v -i warp "$log" | tail -9; fi; echo; } >> /tmp/summary.md
  echo "grid $n $head rc=$rc in $(( $(date +%s) - t0 )) s"
}
