# A cohort fit on Kubernetes: an Indexed Job of 16 pods (4 at a time), one GPU each, every pod
# fitting its shard of the manifest into one output folder on a shared volume, then a Job that
# merges the shards' results (docs/cohorts.md#kubernetes).
#
# Kubernetes numbers the pods of an Indexed Job 0..completions-1 and gives each its number in
# JOB_COMPLETION_INDEX; b3d-wgpu takes that as the shard out of --shards, so --shards must equal
# `completions` (16 here: change both together). Pod k fits rows k, k+16, k+32, … A failed pod is
# retried for its own index only (backoffLimitPerIndex, Kubernetes 1.29 or later), and a retry
# skips the rows its predecessor finished.
#
#   # 1. the volume and the shards (put the manifest and the inputs on the volume first, e.g.
#   #    with `kubectl cp` into a pod that mounts it; manifest paths are relative to its folder)
#   kubectl apply -f examples/cohort/k8s-indexed-job.yaml -l b3d-wgpu/step=run
#   # wait until the Job has finished, completed or failed (merge lists what failed)
#   until kubectl get job b3d-fit -o jsonpath='{.status.conditions[?(@.status=="True")].type}' \
#       | grep -qE 'Complete|Failed'; do sleep 60; done
#   # 2. the merge: cohort.csv / cohort.json (and eval's tables where rows have a reference)
#   #    in /data/out/fit/cohort; it fails, after writing them, if any input is missing or failed
#   kubectl apply -f examples/cohort/k8s-indexed-job.yaml -l b3d-wgpu/step=merge
#   kubectl logs -f job/b3d-merge
#
# Re-running: delete the Job (`kubectl delete job b3d-fit`) and apply it again; rows already
# done are skipped, failed rows and rows of killed pods are retried.
#
# The image is the project's Dockerfile, pushed to a registry the cluster can pull from. GPUs
# come through the NVIDIA device plugin (or GPU operator); NVIDIA_DRIVER_CAPABILITIES must
# include `graphics`, which is what mounts the NVIDIA Vulkan driver that wgpu uses.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: b3d-cohort
  labels:
    b3d-wgpu/step: run
spec:
  # ReadWriteMany: the 4 pods run on any nodes and all write into one output folder.
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 100Gi
---
apiVersion: batch/v1
kind: Job
metadata:
  name: b3d-fit
  labels:
    b3d-wgpu/step: run
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 4
  backoffLimitPerIndex: 2
  template:
    metadata:
      labels:
        app.kubernetes.io/name: b3d-wgpu
    spec:
      # Per-index retries need Never: a failed pod is replaced by a new pod with the same index.
      restartPolicy: Never
      containers:
        - name: fit
          image: registry.example.org/lab/b3d-wgpu:latest
          args:
            - fit
            - --manifest
            - /data/manifest-fit.csv
            - --out
            - /data/out/fit
            - --shards
            - "16"
            - --solver
            - gpu
          env:
            # Kubernetes sets JOB_COMPLETION_INDEX itself in Indexed mode; spelled out here so
            # that the shard's source is visible (and works where the variable is not injected).
            - name: JOB_COMPLETION_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: metadata.annotations['batch.kubernetes.io/job-completion-index']
            - name: NVIDIA_DRIVER_CAPABILITIES
              value: compute,utility,graphics
          resources:
            limits:
              nvidia.com/gpu: 1
              memory: 8Gi
            requests:
              cpu: "2"
              memory: 4Gi
          volumeMounts:
            - name: cohort
              mountPath: /data
      volumes:
        - name: cohort
          persistentVolumeClaim:
            claimName: b3d-cohort
---
apiVersion: batch/v1
kind: Job
metadata:
  name: b3d-merge
  labels:
    b3d-wgpu/step: merge
spec:
  # merge reads status records and scores on the CPU: no GPU, and nothing a retry would change
  # (a non-zero exit means inputs are missing or failed, listed in its log and tables).
  backoffLimit: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: registry.example.org/lab/b3d-wgpu:latest
          args:
            - merge
            - --manifest
            - /data/manifest-fit.csv
            - --out
            - /data/out/fit
          resources:
            requests:
              cpu: "1"
              memory: 2Gi
          volumeMounts:
            - name: cohort
              mountPath: /data
      volumes:
        - name: cohort
          persistentVolumeClaim:
            claimName: b3d-cohort
