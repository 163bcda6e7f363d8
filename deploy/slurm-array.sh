#!/usr/bin/env bash
# One shard of a psicert run per Slurm array task, then one dependent job that merges them.
#
#   SHARDS=16 sbatch --array=1-16 deploy/slurm-array.sh run  --preset crossing --set agents=3 --set reference_rollouts=100000000
#   sbatch --dependency=afterok:<array job id> deploy/slurm-array.sh merge
#
# Every task writes $OUT_DIR/part-<I>-of-<N>.json (atomically) and checkpoints to
# $OUT_DIR/ckpt-<I>-of-<N>.json, so a pre-empted task that Slurm requeues
# (sbatch --requeue) continues where it stopped. The merged certificate is byte-identical to an
# unsharded run with the same arguments.
#SBATCH --job-name=psicert
#SBATCH --cpus-per-task=8
#SBATCH --time=04:00:00
#SBATCH --output=psicert-%A_%a.log
set -euo pipefail

PSICERT="${PSICERT:-psicert}"
OUT_DIR="${OUT_DIR:-psicert-shards}"
mkdir -p "$OUT_DIR"
mode="${1:?usage: slurm-array.sh run|merge [psicert run arguments]}"
shift

case "$mode" in
run)
    n="${SHARDS:-${SLURM_ARRAY_TASK_COUNT:?set SHARDS or run as an array job}}"
    i="${SLURM_ARRAY_TASK_ID:?run as an array job (sbatch --array=1-N)}"
    part="$OUT_DIR/part-$i-of-$n.json"
    cp="$OUT_DIR/ckpt-$i-of-$n.json"
    [ -f "$part" ] && { echo "shard $i/$n already done: $part"; exit 0; }
    resume=()
    [ -f "$cp" ] && resume=(--resume "$cp")
    "$PSICERT" run "$@" --threads "${SLURM_CPUS_PER_TASK:-1}" --shard "$i/$n" \
        --checkpoint "$cp" "${resume[@]}" --out "$part" --quiet
    ;;
merge)
    "$PSICERT" merge "$OUT_DIR"/part-*-of-*.json --out "$OUT_DIR/certificate.json"
    ;;
*)
    echo "unknown mode $mode: run or merge" >&2
    exit 2
    ;;
esac
