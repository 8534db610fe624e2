# The CUDA deployment: `kubectl apply -k deploy/k8s/gpu`. The base with one NVIDIA GPU per pod,
# the CUDA image (docs/deployment.md "CUDA hosts": uhmr-service:cuda) and UHMR_DEVICE=cuda:0.
# Needs the NVIDIA device plugin (or GPU operator) on the cluster's GPU nodes.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../base
images:
  - name: uhmr-service
    newTag: cuda
patches:
  - path: deployment-gpu.yaml
  - path: configmap-gpu.yaml
  - path: hpa-gpu.yaml
