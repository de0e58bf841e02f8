#
# Fuses the depth folder of retrofit-reconstruct (reconstruct-job.yaml) into one cloud, once that
# Job is complete.
apiVersion: batch/v1
kind: Job
metadata:
  name: retrofit-fuse
spec:
  completions: 1
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: fuse
          image: retrofit:latest
          command: [retrofit, fuse, /data/scene, --depth-dir, /data/depth, --out, /data/cloud.ply]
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
