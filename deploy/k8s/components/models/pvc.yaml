# Every pod mounts the same files read-only, possibly on different nodes: ReadOnlyMany (or
# ReadWriteMany, e.g. NFS or a cloud file share, which also lets you fill it from a helper pod).
# With the cluster's default StorageClass unless you set storageClassName; bind it to a
# pre-populated PersistentVolume with spec.volumeName.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: uhmr-models
  labels:
    app.kubernetes.io/name: uhmr-service
    app.kubernetes.io/instance: uhmr-service
    app.kubernetes.io/component: models
    app.kubernetes.io/part-of: u-hmr
    app.kubernetes.io/managed-by: kustomize
spec:
  accessModes: ["ReadOnlyMany"]
  resources:
    requests:
      storage: 5Gi
