# Sourced by the one-call device scripts (set DEADLINE's default before sourcing): a clock that
# cuts each stage to what is left of DEADLINE seconds, and a check that the carried wheels import.
START=$(date +%s); DEADLINE=${DEADLINE:-450}
mkdir -p /tmp/logs
# Seconds left, at most $1 (default: no cap).
left() { local l=$(( DEADLINE - ($(date +%s) - START) )); [ "$l" -lt "${1:-$l}" ] && echo "$l" || echo "${1:-$l}"; }
# stage CAP CMD...: runs CMD under timeout min(CAP, left); skipped when 10 s or less are left.
stage() { local t; t=$(left "$1"); shift; if [ "$t" -le 10 ]; then echo "skipped (no time): $*"; return 1; fi; timeout "$t" "$@"; }
# Session 10 lost a whole call to mujoco 4.1.0 next to mujoco-core 4.0.1: fail at once on a bad wheel
# set (make .whl with prepare.sh, i.e. fetch-wheels.sh *after* `pip install -e .` on the CPU machine);
# session 13 lost one to gymnasium.envs.mujoco's glfw import, hence the submodule.
# PREFLIGHT=0 skips it for calls that carry no wheels (diffuser training imports none of them).
[ "${PREFLIGHT:-1}" = 0 ] || python3 -c "import mujoco, mujoco.mjx, brax, gymnasium.envs.mujoco" > /tmp/logs/preflight.log 2>&1 || { echo "preflight failed:"; grep -v warp /tmp/logs/preflight.log | tail -3; exit 1; }
