#!/bin/bash
#SBATCH --job-name=hrp-stage
#SBATCH --cpus-per-task=16
#SBATCH --mem=32G
#SBATCH --time=12:00:00
# One shard of a per-clip stage (ingest, detect or extract) as a job array task, or its merge.
# Submit from the repository root with the project's environment active (sbatch passes it on):
#   sbatch --array=0-<N-1> scripts/cluster/stage.sbatch <stage>                      N shards
#   sbatch scripts/cluster/stage.sbatch <stage> --merge --num-shards <N>            their merge
# The command is the stage's own from dvc.yaml, so that `dvc commit` records exactly it.
set -euo pipefail
stage=${1:?usage: stage.sbatch ingest|detect|extract [--merge --num-shards N]}
shift
read -ra cmd <<< "$(python -c 'import sys, yaml; print(yaml.safe_load(open("dvc.yaml"))["stages"][sys.argv[1]]["cmd"])' "$stage")"
if [[ -n "${SLURM_ARRAY_TASK_ID:-}" ]]; then
  # --array=0-<N-1>: task I is shard I of N.
  exec "${cmd[@]}" --shard-index "$((SLURM_ARRAY_TASK_ID - ${SLURM_ARRAY_TASK_MIN:-0}))" --num-shards "$SLURM_ARRAY_TASK_COUNT" "$@"
fi
exec "${cmd[@]}" "$@"
