#!/usr/bin/env bash
# Merges the shards of a servo batch into OUT/batch and, when BASELINE is set, checks the
# merged batch against it (`servo check`: exit 1 on a regression, so the job fails).
# Submitted by `submit` after every shard task succeeded; runs as a plain script under
# `submit --local`.
#
#   SERVO, OUT   as for shard.sbatch
#   SHARDS       the number of shards
#   BASELINE     a baseline TOML for `servo check`, may be empty
#SBATCH --job-name=servo-merge
#SBATCH --cpus-per-task=1
set -euo pipefail
: "${SERVO:?}" "${OUT:?}" "${SHARDS:?}"
# Its exit status, for `submit --wait` (which cannot tell a failed merge from one that Slurm
# never started because a shard failed).
trap 'echo $? > "$OUT/slurm/merge.status"' EXIT
shards=()
for k in $(seq 1 "$SHARDS"); do shards+=("$OUT/shards/$k"); done
"$SERVO" merge "${shards[@]}" --out "$OUT/batch"
if [ -n "${BASELINE:-}" ]; then
  "$SERVO" check "$OUT/batch" --baseline "$BASELINE"
fi
