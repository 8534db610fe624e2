# Scale out by pods: each pod is one process with one model and one batcher (docs/deployment.md),
# so more throughput means more pods, never more workers in a pod.
# The target is CPU utilisation against the pod's CPU request (2 cores): a saturated pod runs
# both cores, 70% leaves room for a new pod to load (seconds to a minute) before the others
# start refusing with 429. Refusals cost little CPU (the body is not read), so a pod shedding
# load still reads as busy and the HPA keeps scaling up until maxReplicas.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: uhmr-service
  labels:
    app.kubernetes.io/name: uhmr-service
    app.kubernetes.io/instance: uhmr-service
    app.kubernetes.io/component: api
    app.kubernetes.io/part-of: u-hmr
    app.kubernetes.io/managed-by: kustomize
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: uhmr-service
  minReplicas: 2
  maxReplicas: 8
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      # Add up to two pods a minute, at once: a burst is short, a new pod needs time to load.
      stabilizationWindowSeconds: 0
      policies:
        - type: Pods
          value: 2
          periodSeconds: 60
    scaleDown:
      # Remove one pod every two minutes after five quiet minutes, so a pause between bursts
      # does not throw away warm pods.
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 120
