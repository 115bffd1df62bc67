#!/usr/bin/env bash
# One shard of a servo batch: task K of an array of M runs `servo batch --shard K/M`.
# Submitted by `submit` (which sets the variables below); under `submit --local` the same
# file runs as a plain script with SLURM_ARRAY_TASK_ID and SLURM_ARRAY_TASK_COUNT set.
#
#   SERVO        the servo binary
#   SCENE        the scene file
#   RUNS, SEED   the whole batch's --runs and --seed
#   OUT          the batch folder: this task writes OUT/shards/K
#   BATCH_ARGS   further `servo batch` options (--law ..., --logs ...), may be empty
#
# A task that is requeued (preempted, node failure) finishes its shard with --resume, keeping
# the runs already written.
#SBATCH --job-name=servo-shard
#SBATCH --cpus-per-task=1
set -euo pipefail
: "${SERVO:?}" "${SCENE:?}" "${RUNS:?}" "${SEED:?}" "${OUT:?}"
k=${SLURM_ARRAY_TASK_ID:?not an array task}
m=${SLURM_ARRAY_TASK_COUNT:?not an array task}
dir="$OUT/shards/$k"
resume=()
[ -f "$dir/batch.json" ] && resume=(--resume)
# shellcheck disable=SC2086  # BATCH_ARGS is a list of options
exec "$SERVO" batch "$SCENE" --runs "$RUNS" --seed "$SEED" --shard "$k/$m" \
  --jobs "${SLURM_CPUS_PER_TASK:-1}" --out "$dir" --quiet "${resume[@]}" ${BATCH_ARGS:-}
