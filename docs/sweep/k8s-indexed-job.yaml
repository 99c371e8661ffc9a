# One phase of a `dreamitate experiment` as a Kubernetes Indexed Job (docs/sweep.md); the
# k8s.sh beside it fills in the ${...} fields with envsubst and applies the phases in order.
#
# Every pod mounts the same ReadWriteMany volume at /shared (the experiment's --out must lie
# on it) and runs the image's `dreamitate` binary. Pod i of phase P runs the i-th job line of
# phase P of the list, which it computes itself (listing is deterministic and writes nothing);
# the merge is phase 3 with one pod. Each index is retried once (backoffLimitPerIndex, Kubernetes
# 1.29 or later), the others going on.
apiVersion: batch/v1
kind: Job
metadata:
  name: ${NAME}-p${PHASE}
  labels:
    app: dreamitate-sweep
    sweep: ${NAME}
spec:
  completionMode: Indexed
  completions: ${COMPLETIONS}
  parallelism: ${COMPLETIONS}
  backoffLimitPerIndex: 1
  maxFailedIndexes: ${COMPLETIONS}
  template:
    metadata:
      labels:
        app: dreamitate-sweep
        sweep: ${NAME}
    spec:
      restartPolicy: Never
      containers:
        - name: job
          image: ${IMAGE}
          env:
            - name: EXPERIMENT
              value: "${EXPERIMENT}"
            - name: PHASE
              value: "${PHASE}"
            - name: RAYON_NUM_THREADS
              value: "${CPUS}"
          command: ["/bin/sh", "-c"]
          args:
            - |
              set -eu
              if [ "$PHASE" = 3 ]; then
                exec dreamitate experiment $EXPERIMENT --merge
              fi
              line=$(dreamitate experiment $EXPERIMENT --list-jobs \
                | grep -E "\"phase\":$PHASE[,}]" | sed -n "$((JOB_COMPLETION_INDEX + 1))p")
              id=$(printf '%s\n' "$line" | sed -E 's/.*"id":"([^"]*)".*/\1/')
              [ -n "$id" ] || { echo "no job $JOB_COMPLETION_INDEX in phase $PHASE" >&2; exit 2; }
              exec dreamitate experiment $EXPERIMENT --job "$id"
          resources:
            requests:
              cpu: "${CPUS}"
            limits:
              cpu: "${CPUS}"
          volumeMounts:
            - name: shared
              mountPath: /shared
      volumes:
        - name: shared
          persistentVolumeClaim:
            claimName: ${CLAIM}
