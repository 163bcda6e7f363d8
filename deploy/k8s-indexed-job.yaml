# One shard of a psicert run per pod of a Kubernetes Indexed Job; JOB_COMPLETION_INDEX (0-based)
# selects the shard. Parts and checkpoints go to a shared volume, so a pod that is rescheduled
# resumes from its checkpoint. When the Job completes, merge the parts:
#
#   kubectl apply -f deploy/k8s-indexed-job.yaml
#   kubectl wait --for=condition=complete job/psicert --timeout=24h
#   psicert merge /shards/part-*-of-16.json --out certificate.json   # e.g. from a pod mounting the volume
#
# Adapt: the image (any image with the psicert binary, and a Vulkan driver for --backend gpu),
# the shard count (completions = parallelism = SHARDS), the run arguments and the volume.
apiVersion: batch/v1
kind: Job
metadata:
  name: psicert
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 3
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: psicert:latest
          env:
            - name: SHARDS
              value: "16"
          command: ["/bin/sh", "-c"]
          args:
            - |
              set -eu
              i=$((JOB_COMPLETION_INDEX + 1))
              part=/shards/part-$i-of-$SHARDS.json
              cp=/shards/ckpt-$i-of-$SHARDS.json
              [ -f "$part" ] && exit 0
              resume=""
              [ -f "$cp" ] && resume="--resume $cp"
              exec psicert run --preset crossing --set agents=3 --set reference_rollouts=100000000 \
                --shard "$i/$SHARDS" --checkpoint "$cp" $resume --out "$part" --quiet
          resources:
            requests:
              cpu: "8"
              memory: 2Gi
          volumeMounts:
            - name: shards
              mountPath: /shards
      volumes:
        - name: shards
          persistentVolumeClaim:
            claimName: psicert-shards
