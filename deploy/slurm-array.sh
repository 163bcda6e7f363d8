#!/usr/bin/env bash
# One task of a psicert job array on Slurm, or the merge of them all (docs/guide.md, "Job
# arrays"). Every task and the merge call `psicert task`, the logic the Kubernetes manifest calls
# too; this script only maps Slurm's environment onto it.
#
#   export SHARDS=16 OUT_DIR=/shared/psicert-crossing PSICERT=/shared/bin/psicert
#   args=(--preset crossing --set agents=3 --set reference_rollouts=100000000)
#   jid=$(sbatch --parsable --array=1-$SHARDS --cpus-per-task=8 --time=04:00:00 \
#       deploy/slurm-array.sh run "${args[@]}")
#   sbatch --dependency=afterany:$jid --output=psicert-merge-%j.log deploy/slurm-array.sh merge "${args[@]}"
#
# SHARDS (required): the number of shards, the array's size, the same for every task, a
# resubmitted one and the merge. OUT_DIR (default psicert-shards, relative to the submission
# folder): on a filesystem every node sees. PSICERT (default psicert on PATH). CPUs and time
# come from the submission (--cpus-per-task, --time), never from this file. The mode is run,
# sweep (the arguments of `psicert sweep`) or merge (the same arguments as the tasks).
#SBATCH --job-name=psicert
#SBATCH --output=psicert-%A_%a.log
#SBATCH --open-mode=append
#SBATCH --requeue
set -euo pipefail

PSICERT="${PSICERT:-psicert}"
OUT_DIR="${OUT_DIR:-psicert-shards}"
mode="${1:?usage: slurm-array.sh run|sweep|merge [arguments of psicert run or sweep]}"
shift
n="${SHARDS:?set SHARDS=N, the number of shards (the size of the array), for every task, a resubmitted one and the merge}"

case "$mode" in
run | sweep)
    i="${SLURM_ARRAY_TASK_ID:?run as an array job: SHARDS=$n sbatch --array=1-$n ...}"
    # The log is appended to (--open-mode=append): a requeued task's attempts follow each other.
    echo "psicert task $i/$n: Slurm job ${SLURM_ARRAY_JOB_ID:-?}_$i (job ${SLURM_JOB_ID:-?}), restart ${SLURM_RESTART_COUNT:-0}, on $(hostname)" >&2
    exec "$PSICERT" task "$mode" --dir "$OUT_DIR" --task "$i" --tasks "$n" \
        --cpus "${SLURM_CPUS_PER_TASK:-${SLURM_CPUS_ON_NODE:-0}}" -- "$@"
    ;;
merge)
    exec "$PSICERT" task merge --dir "$OUT_DIR" --tasks "$n" -- "$@"
    ;;
*)
    echo "slurm-array.sh: unknown mode $mode: run, sweep or merge" >&2
    exit 2
    ;;
esac
