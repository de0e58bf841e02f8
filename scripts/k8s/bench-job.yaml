# A benchmark as an Indexed Job: pod I runs shard I of `retrofit bench`; --shard auto reads
# JOB_COMPLETION_INDEX, and --shard-count must equal `completions`. Finished pairs are skipped,
# so a failed pod may simply run again (backoffLimit). When the Job is complete, apply
# bench-merge-job.yaml (run-bench.sh does both). The image holds the retrofit binary on PATH.
apiVersion: batch/v1
kind: Job
metadata:
  name: retrofit-bench
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimit: 4
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: bench
          image: retrofit:latest
          command:
            - retrofit
            - bench
            - /data/MANIFEST.toml
            - --out
            - /data/bench
            - --shard
            - auto
            - --shard-count
            - "4"
          resources:
            requests:
              cpu: "4"
              memory: 8Gi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: retrofit-data
