# The CPU deployment of the U-HMR service: `kubectl apply -k deploy/k8s/base`.
# docs/kubernetes.md explains every object; tests/unit/deploy/test_k8s.py renders and validates it.
# Only resources, components, patches (strategic merge, by path) and images are used here, the
# subset of kustomize that the test's renderer implements.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - deployment.yaml
  - service.yaml
  - hpa.yaml
  - pdb.yaml
