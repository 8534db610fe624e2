# Optional: your own SMPL file and checkpoints from a PersistentVolumeClaim, mounted read-only at
# /models (docs/deployment.md "Mount layout"). The image serves without it (embedded body, demo
# checkpoint). Add it to an overlay with `components: [../components/models]` (the path
# relative to that overlay) and select the files with UHMR_* entries in the ConfigMap, e.g.
# UHMR_CHECKPOINT: /models/uhmr_h36m.safetensors (docs/kubernetes.md).
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
resources:
  - pvc.yaml
patches:
  - path: deployment-models.yaml
