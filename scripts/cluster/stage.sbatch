#!/bin/bash
#SBATCH --job-name=hrp-stage
#SBATCH --cpus-per-task=16
#SBATCH --mem=32G
#SBATCH --time=12:00:00
# One shard of a per-clip stage (ingest, detect or extract) as a job array task, or its merge.
# Submit from the repository root with the project's environment active (sbatch passes it on):
#   sbatch --array=0-<N-1> scripts/cluster/stage.sbatch <stage> <N>          task I: shard I of N
#   sbatch --array=3 scripts/cluster/stage.sbatch <stage> <N>                shard 3 again
#   sbatch scripts/cluster/stage.sbatch <stage> <N> --merge                  the merge of the N parts
# The command is the stage's own from dvc.yaml, so that `dvc commit` records exactly it.
set -euo pipefail
usage="usage: stage.sbatch ingest|detect|extract N [--merge]"
stage=${1:?$usage}
n=${2:?$usage}
read -ra cmd <<< "$(python -c 'import sys, yaml; print(yaml.safe_load(open("dvc.yaml"))["stages"][sys.argv[1]]["cmd"])' "$stage")"
if [[ ${3:-} == --merge ]]; then
  exec "${cmd[@]}" --merge --num-shards "$n"
fi
exec "${cmd[@]}" --shard-index "${SLURM_ARRAY_TASK_ID:?not an array task: sbatch --array=0-$((n - 1)) ...}" --num-shards "$n"
