#!/usr/bin/env bash
# A `dreamitate experiment` as Slurm job arrays, one per phase of its job list (docs/sweep.md).
#
# Submit from a login node, with the experiment's arguments in EXPERIMENT (--out on a file
# system every node mounts; arguments without spaces) and the binary's path in DREAMITATE if
# it is not on the nodes' PATH:
#
#   EXPERIMENT="--task block-on-block --seeds 5 --out /shared/exp-bob" bash slurm.sh
#
# Phase 0 (shared artefacts) runs first; phase 1 (one task per detector seed) once it
# succeeded; phase 2 (one task per learning run) once every detector succeeded; the merge
# (phase 3) once the artefact phases succeeded and every run ended, failed or not (the report
# lists lost runs). Each task asks for the largest `cpus` of its phase and sizes its thread
# pool to it. A task whose node fails is requeued by Slurm (--requeue) once; a task that exits
# non-zero is not retried by Slurm: resubmit its index by hand (`sbatch --array=K slurm.sh task
# PHASE` with the same environment), its stages resume. Extra sbatch options (partition, time,
# account) go in SBATCH_OPTIONS.
set -euo pipefail
DREAMITATE=${DREAMITATE:-dreamitate}
: "${EXPERIMENT:?set EXPERIMENT to the experiment arguments (with --out on a shared file system)}"
export DREAMITATE EXPERIMENT

# The job lines of one phase, in list order (keys are written in sorted order, "phase" among
# them, so this match is exact).
phase_lines() {
    # shellcheck disable=SC2086 # EXPERIMENT is a list of words
    "$DREAMITATE" experiment $EXPERIMENT --list-jobs | grep -E "\"phase\":$1[,}]" || true
}

if [ "${1:-}" = task ]; then
    phase=$2
    export RAYON_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
    if [ "$phase" = 3 ]; then
        # shellcheck disable=SC2086
        exec "$DREAMITATE" experiment $EXPERIMENT --merge
    fi
    line=$(phase_lines "$phase" | sed -n "$((SLURM_ARRAY_TASK_ID + 1))p")
    id=$(printf '%s\n' "$line" | sed -E 's/.*"id":"([^"]*)".*/\1/')
    [ -n "$id" ] || { echo "no job $SLURM_ARRAY_TASK_ID in phase $phase" >&2; exit 2; }
    # One retry: a task requeued once runs again; requeued a second time, it stops.
    if [ "${SLURM_RESTART_COUNT:-0}" -ge 2 ]; then
        echo "job $id failed twice" >&2
        exit 1
    fi
    # shellcheck disable=SC2086
    exec "$DREAMITATE" experiment $EXPERIMENT --job "$id"
fi

self=$(cd "$(dirname "$0")" && pwd)/$(basename "$0")
ok_dep=""    # the artefact phases every later phase needs to have succeeded
run_dep=""   # the runs, which the merge waits for whatever became of them
for phase in 0 1 2 3; do
    if [ "$phase" = 3 ]; then
        n=1
        cpus=1
    else
        lines=$(phase_lines "$phase")
        [ -n "$lines" ] || continue
        n=$(printf '%s\n' "$lines" | wc -l)
        cpus=$(printf '%s\n' "$lines" | sed -E 's/.*"cpus":([0-9]+).*/\1/' | sort -n | tail -1)
    fi
    dep=$ok_dep
    if [ "$phase" = 3 ] && [ -n "$run_dep" ]; then
        dep=${dep:+$dep,}afterany:$run_dep
    fi
    # shellcheck disable=SC2086 # SBATCH_OPTIONS is a list of words
    id=$(sbatch --parsable --requeue --job-name="dreamitate-p$phase" --array="0-$((n - 1))" \
        --cpus-per-task="$cpus" ${dep:+--dependency="$dep"} ${SBATCH_OPTIONS:-} \
        "$self" task "$phase")
    id=${id%%;*}
    echo "phase $phase: $n task(s), job $id"
    case $phase in
        0 | 1) ok_dep=afterok:$id ;;
        2) run_dep=$id ;;
    esac
done
