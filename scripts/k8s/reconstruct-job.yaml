#
# A sharded reconstruction as an Indexed Job: pod I computes shard I of the scene's views into
# the shared depth folder, without fusing; --shard-count must equal `completions`. When the Job
# is complete, apply fuse-job.yaml (run-reconstruct.sh does both).
apiVersion: batch/v1
kind: Job
metadata:
  name: retrofit-reconstruct
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimit: 4
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: reconstruct
          image: retrofit:latest
          command:
            - retrofit
            - reconstruct
            - /data/scene
            - --depth-dir
            - /data/depth
            - --shard
            - auto
            - --shard-count
            - "4"
            - --no-fuse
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
