# The claim at /models, read-only; the files must be readable by uid/gid 10001 (fsGroup in the
# base Deployment, or world-readable).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: uhmr-service
spec:
  template:
    spec:
      containers:
        - name: uhmr
          volumeMounts:
            - name: models
              mountPath: /models
              readOnly: true
      volumes:
        - name: models
          persistentVolumeClaim:
            claimName: uhmr-models
            readOnly: true
