# The device plugin shows the pod only its own GPU, as device 0.
apiVersion: v1
kind: ConfigMap
metadata:
  name: uhmr-service-config
data:
  UHMR_DEVICE: "cuda:0"
