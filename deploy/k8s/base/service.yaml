# A stable in-cluster address for the pods: port 80 -> the container's port "http" (8000).
# Only ready pods (readinessProbe on /ready) receive traffic.
apiVersion: v1
kind: Service
metadata:
  name: uhmr-service
  labels:
    app.kubernetes.io/name: uhmr-service
    app.kubernetes.io/instance: uhmr-service
    app.kubernetes.io/component: api
    app.kubernetes.io/part-of: u-hmr
    app.kubernetes.io/managed-by: kustomize
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: uhmr-service
    app.kubernetes.io/instance: uhmr-service
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
      appProtocol: http
