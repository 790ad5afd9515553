#!/bin/bash
# ingest -> detect -> extract on a Slurm cluster: each stage as a job array of N shards, then its
# merge, each stage after the previous stage's merge; last, `dvc commit` records the three stages
# in dvc.lock as if `dvc repro extract` had run them. Run from the repository root with the
# project's environment active; extra arguments go to every sbatch call (e.g. --partition=cpu).
#   scripts/cluster/submit.sh N [sbatch options]
set -euo pipefail
n=${1:?usage: scripts/cluster/submit.sh N [sbatch options]}
shift
after=()
for stage in ingest detect extract; do
  shards=$(sbatch --parsable "${after[@]}" "$@" --array=0-$((n - 1)) scripts/cluster/stage.sbatch "$stage" "$n")
  merge=$(sbatch --parsable --dependency=afterok:"${shards%%;*}" "$@" scripts/cluster/stage.sbatch "$stage" "$n" --merge)
  after=(--dependency=afterok:"${merge%%;*}")
  echo "$stage: $n shards in job ${shards%%;*}, merge in job ${merge%%;*}"
done
commit=$(sbatch --parsable "${after[@]}" "$@" --job-name=hrp-commit --wrap "dvc commit --force ingest detect extract")
echo "dvc commit in job ${commit%%;*}"
