# One shard of a psicert run per pod of a Kubernetes Indexed Job (docs/guide.md, "Job arrays").
# Each pod calls `psicert task`, the logic deploy/slurm-array.sh calls too: its part goes to a
# volume every pod mounts, a rescheduled pod resumes from its checkpoint, a part or checkpoint
# of other arguments is refused, and a finished task's checkpoint is removed. When the Job
# completes, merge the parts with the same arguments, from a pod that mounts the volume:
#
#   kubectl apply -f deploy/k8s-indexed-job.yaml
#   kubectl wait --for=condition=complete job/psicert --timeout=24h
#   psicert task merge --dir /shards --tasks 16 -- --preset crossing --set agents=3 --set reference_rollouts=100000000
#
# Adapt: the image (any image with the psicert binary, and a Vulkan driver for --backend gpu),
# the shard count (completions = parallelism = SHARDS), the arguments and the volume; --cpus
# follows the pod's CPU request.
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
              exec psicert task run --dir /shards --task "$((JOB_COMPLETION_INDEX + 1))" --tasks "$SHARDS" --cpus 8 \
                -- --preset crossing --set agents=3 --set reference_rollouts=100000000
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
