#!/bin/bash
# The device copies the working tree (tracked files included) plus what `carry` names, 64 MiB at most.
# The committed checkpoints (jaxplan/assets/models: ~54 MB, ~130 MB with session 43's five diffusers) and
# the wheels (.whl, ~14 MB) together pass that (session 13's first call was refused).
# `slim_tree.sh on` takes them out of the working tree but keeps every manifest.json (prepare.sh reads them;
# without them session 43's first dataset runs failed) (git sparse-checkout; git still tracks them,
# nothing is deleted from history); `slim_tree.sh off` puts them back. Run `off` before the tests.
# LEAN=1 with `on` also leaves out docs/ and jaxplan/assets/policies/ (5.0 MB; only the dataset and PPO
# scripts read the policies): room for one more 5.7-MB ensemble beside two datasets' diffusers and ensembles.
# Usage: [LEAN=1] bash tools/device/slim_tree.sh on [PATH ...]|off|size   (PATHs to keep: repo paths or paths under the models folder)
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
case "${1:-}" in
  on) shift; lean=(); [ "${LEAN:-0}" = 1 ] && lean=('!/docs/' '!/jaxplan/assets/policies/')
      keep=()
      for p in "$@"; do  # repo paths or paths under the models folder; a missing one is an error, not a silent skip
        case "$p" in jaxplan/assets/models/*) ;; *) p=jaxplan/assets/models/$p ;; esac
        git cat-file -e "HEAD:$p" 2>/dev/null || [ -f "$p" ] || { echo "$0: $p: no such model file" >&2; exit 2; }
        keep+=("/$p")
      done
      git sparse-checkout set --no-cone '/*' '!/jaxplan/assets/models/' ${lean[@]+"${lean[@]}"} \
        '/jaxplan/assets/models/*/manifest.json' ${keep[@]+"${keep[@]}"} ;;
  off) git sparse-checkout disable ;;
  size) ;;
  *) echo "usage: $0 on [PATH ...]|off|size" >&2; exit 2 ;;
esac
# What travels without carry: tracked files present in the tree and untracked files git does not ignore.
{ git ls-files -t | awk '$1 != "S" {print substr($0, 3)}'; git ls-files --others --exclude-standard; } \
  | while read -r f; do [ -f "$f" ] && stat -c %s "$f"; done | awk '{s += $1} END {printf "working tree that travels: %.1f MiB (+ carry; 64 MiB in all)\n", s / 1048576}'
