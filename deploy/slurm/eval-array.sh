#!/usr/bin/env bash
#
# Sharded `edf eval` as a Slurm job array (README.md, "Scale-out: sharded evaluation, Slurm and Ray").
#
# Array task I of N runs `edf eval --shard I/N` into $EDF_OUT/shards/I; a job that depends on
# the whole array (afterok) joins the N shards with `edf merge-reports` into $EDF_OUT
# (report.md, report.csv, report.json and the per-episode files), the report one unsharded
# `edf eval` of the same range writes, timings apart.
#
# Submit both jobs from the repository root of a built checkout
# (`cargo build --release -p edf-cli`):
#
#   deploy/slurm/eval-array.sh submit 8 --run runs/mug-on-hanger-cpu-s0 --scenario all --episodes 50
#
# which runs
#
#   sbatch --parsable --array=0-7 deploy/slurm/eval-array.sh --run … --scenario all --episodes 50
#   sbatch --dependency=afterok:JOBID --wrap "EDF_BIN merge-reports --force --out EDF_OUT \
#       EDF_OUT/shards/0 … EDF_OUT/shards/7"
#
# (`sbatch --array=0-7 deploy/slurm/eval-array.sh ARGS…` alone runs the shards; merge them
# afterwards with `deploy/slurm/eval-array.sh merge 8`.) The arguments after N are passed to
# every `edf eval`: all tasks must get the same ones, and --out, --shard, --resume and --force
# are the script's. The array must be 0-(N-1) (a `%` throttle is fine): the task id is the
# shard index and the task count N.
#
# Environment (sbatch exports the submitting shell's environment to the jobs):
#   EDF_BIN   the edf binary                                  [target/release/edf]
#   EDF_OUT   the evaluation folder                           [runs/eval-array]
#
# Each task passes --resume, so a requeued task (--requeue, preemption) or a resubmission with
# the same N and arguments keeps the episodes its shard already has and runs the rest; the
# merge refuses an unfinished shard, naming it. Rayon uses the task's --cpus-per-task.
#
#SBATCH --job-name=edf-eval
#SBATCH --array=0-7
#SBATCH --cpus-per-task=2
#SBATCH --mem=8G
#SBATCH --time=04:00:00
#SBATCH --output=edf-eval-%A_%a.out
#SBATCH --requeue

set -euo pipefail

EDF_BIN=${EDF_BIN:-target/release/edf}
EDF_OUT=${EDF_OUT:-runs/eval-array}

die() {
    echo "eval-array.sh: $*" >&2
    exit 2
}

# The N shard folders, one per line.
shard_dirs() {
    local n=$1 i
    for ((i = 0; i < n; i++)); do
        printf '%s\n' "$EDF_OUT/shards/$i"
    done
}

check_count() {
    [[ ${1:-} =~ ^[1-9][0-9]*$ ]] || die "expected the shard count N (a positive integer), got '${1:-}'"
}

check_eval_args() {
    local a
    for a in "$@"; do
        case $a in
        --out | --out=* | --shard | --shard=* | --resume | --force)
            die "$a: the script sets --out (from EDF_OUT), --shard and --resume itself, and never passes --force"
            ;;
        esac
    done
}

merge() {
    local n=$1
    local -a dirs
    mapfile -t dirs < <(shard_dirs "$n")
    exec "$EDF_BIN" merge-reports --force --out "$EDF_OUT" "${dirs[@]}"
}

case ${1:-} in
submit)
    shift
    check_count "${1:-}"
    n=$1
    shift
    check_eval_args "$@"
    [[ -x $EDF_BIN ]] || die "EDF_BIN=$EDF_BIN is not an executable (build it with \`cargo build --release -p edf-cli\`)"
    export EDF_BIN EDF_OUT
    jid=$(sbatch --parsable --array="0-$((n - 1))" "$0" "$@")
    jid=${jid%%;*}
    mapfile -t dirs < <(shard_dirs "$n")
    merge_cmd=$(printf '%q ' "$EDF_BIN" merge-reports --force --out "$EDF_OUT" "${dirs[@]}")
    mid=$(sbatch --parsable --job-name=edf-eval-merge --dependency="afterok:$jid" \
        --output="edf-eval-merge-%j.out" --wrap "$merge_cmd")
    mid=${mid%%;*}
    echo "shards: job array $jid (0-$((n - 1)), into $EDF_OUT/shards/); merge: job $mid after all of them succeed (into $EDF_OUT)"
    ;;
merge)
    shift
    check_count "${1:-}"
    [[ $# -eq 1 ]] || die "merge takes the shard count N alone"
    merge "$1"
    ;;
*)
    [[ -n ${SLURM_ARRAY_TASK_ID:-} ]] || die "not a Slurm array task; usage: eval-array.sh submit N [EDF EVAL ARGS…] | eval-array.sh merge N | sbatch --array=0-(N-1) eval-array.sh [EDF EVAL ARGS…]"
    check_eval_args "$@"
    i=$SLURM_ARRAY_TASK_ID
    n=${SLURM_ARRAY_TASK_COUNT:?SLURM_ARRAY_TASK_COUNT is unset (Slurm 18.08 or later sets it)}
    [[ ${SLURM_ARRAY_TASK_MIN:-0} -eq 0 && ${SLURM_ARRAY_TASK_MAX:-$((n - 1))} -eq $((n - 1)) ]] ||
        die "the array is ${SLURM_ARRAY_TASK_MIN}-${SLURM_ARRAY_TASK_MAX} with $n tasks; expected --array=0-$((n - 1))"
    export RAYON_NUM_THREADS=${RAYON_NUM_THREADS:-${SLURM_CPUS_PER_TASK:-1}}
    mkdir -p "$EDF_OUT/shards"
    exec "$EDF_BIN" eval --shard "$i/$n" --out "$EDF_OUT/shards/$i" --resume --quiet "$@"
    ;;
esac
