#!/usr/bin/env bash
# A `dreamitate experiment` on Kubernetes: one Indexed Job per phase of its job list, each
# applied once the phase before it ended (docs/sweep.md). Needs kubectl, envsubst and the
# `dreamitate` binary here (to count the jobs of each phase), an image with the same binary on
# its PATH, and a ReadWriteMany PersistentVolumeClaim mounted at /shared in every pod:
#
#   NAME=exp-bob IMAGE=YOUR-REGISTRY/dreamitate:latest CLAIM=shared \
#   EXPERIMENT="--task block-on-block --seeds 5 --out /shared/exp-bob" bash k8s.sh
#
# Phases 0 and 1 must succeed for the next phase to be applied; the merge (phase 3) is applied
# once phase 2 ended, whatever became of its runs (the report lists lost runs).
set -euo pipefail
: "${NAME:?}" "${IMAGE:?}" "${CLAIM:?}" "${EXPERIMENT:?}"
export NAME IMAGE CLAIM EXPERIMENT
here=$(cd "$(dirname "$0")" && pwd)
# shellcheck disable=SC2086 # EXPERIMENT is a list of words
jobs=$(dreamitate experiment $EXPERIMENT --list-jobs)

# Waits for job/$1 to end; succeeds if it completed, fails if it failed.
wait_for() {
    while true; do
        status=$(kubectl get "job/$1" -o jsonpath='{range .status.conditions[?(@.status=="True")]}{.type} {end}')
        case $status in
            *Complete*) return 0 ;;
            *Failed*) return 1 ;;
        esac
        sleep 10
    done
}

for phase in 0 1 2 3; do
    lines=$(printf '%s\n' "$jobs" | grep -E "\"phase\":$phase[,}]" || true)
    [ -n "$lines" ] || continue
    COMPLETIONS=$(printf '%s\n' "$lines" | wc -l | tr -d ' ')
    CPUS=$(printf '%s\n' "$lines" | sed -E 's/.*"cpus":([0-9]+).*/\1/' | sort -n | tail -1)
    PHASE=$phase
    export COMPLETIONS CPUS PHASE
    envsubst < "$here/k8s-indexed-job.yaml" | kubectl apply -f -
    echo "phase $phase: $COMPLETIONS pod(s)"
    if wait_for "$NAME-p$phase"; then
        continue
    elif [ "$phase" = 2 ]; then
        echo "phase 2: some runs failed twice; the merge reports them" >&2
    else
        echo "phase $phase failed: see kubectl logs -l sweep=$NAME" >&2
        exit 1
    fi
done
echo "report: $(printf '%s\n' "$jobs" | grep -E '"phase":3[,}]' | sed -E 's/.*"out":"([^"]*)".*/\1/')/report.md"
