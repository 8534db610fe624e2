# The service's settings (service/settings.py, docs/service.md "Settings"), read by the pod with
# envFrom. Values are strings. Only settings that matter for this deployment are listed; every
# other one keeps its default. A change here reaches running pods only when they restart:
# `kubectl rollout restart deployment/uhmr-service`. UHMR_API_KEYS belongs in the Secret
# uhmr-service-secrets (see deployment.yaml), never here.
apiVersion: v1
kind: ConfigMap
metadata:
  name: uhmr-service-config
  labels:
    app.kubernetes.io/name: uhmr-service
    app.kubernetes.io/instance: uhmr-service
    app.kubernetes.io/component: api
    app.kubernetes.io/part-of: u-hmr
    app.kubernetes.io/managed-by: kustomize
data:
  UHMR_DEVICE: "cpu"
  # = the container's CPU limit (deployment.yaml): one intra-op thread per core of quota.
  UHMR_TORCH_THREADS: "2"
  # Decoding, detection and cropping threads; they share the same two cores.
  UHMR_PREPARE_THREADS: "2"
  UHMR_DETECTOR: "blazepose"
  # /ready turns 200 only after a warm-up batch, so the first routed request is not a cold one.
  UHMR_WARMUP: "true"
  # Admission control, per pod (the defaults, written out because the memory limit and
  # terminationGracePeriodSeconds in deployment.yaml are sized from them). N pods admit N times
  # as much; beyond it a pod answers 429 too_busy with Retry-After.
  UHMR_MAX_INFLIGHT_REQUESTS: "64"
  UHMR_MAX_WAITING_REQUESTS: "512"
  UHMR_MAX_INFLIGHT_VIEWS: "256"
  UHMR_MAX_INFLIGHT_BYTES: "268435456"
  UHMR_REQUEST_TIMEOUT_S: "60"
  UHMR_RETRY_AFTER_S: "1"
