# Voluntary disruptions (node drains, cluster upgrades) take at most one pod at a time, so with
# the HPA's minReplicas of 2 one pod keeps serving while the other is replaced.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: uhmr-service
  labels:
    app.kubernetes.io/name: uhmr-service
    app.kubernetes.io/instance: uhmr-service
    app.kubernetes.io/component: api
    app.kubernetes.io/part-of: u-hmr
    app.kubernetes.io/managed-by: kustomize
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: uhmr-service
      app.kubernetes.io/instance: uhmr-service
