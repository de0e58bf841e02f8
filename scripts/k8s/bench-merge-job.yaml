# The leaderboard of the benchmark folder, once retrofit-bench (bench-job.yaml) is complete:
# writes /data/bench/leaderboard.md, .csv and .json and prints the table into the pod's log.
apiVersion: batch/v1
kind: Job
metadata:
  name: retrofit-bench-merge
spec:
  completions: 1
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: retrofit:latest
          command: [retrofit, bench, merge, /data/bench]
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: retrofit-data
