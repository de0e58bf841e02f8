# The shared volume every pod of the jobs mounts at /data: the manifest, the scenes, the
# benchmark folder (or the depth folder). It must be ReadWriteMany (NFS, CephFS, a cloud file
# store): the shards of an Indexed Job run on different nodes. Adjust the storage class and size.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: retrofit-data
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests:
      storage: 200Gi
