# One pod per GPU: maxReplicas is the number of GPUs the service may take (here 4; set it to
# yours). CPU utilisation remains the signal: the forward pass runs on the GPU, but decoding,
# detection and cropping run on the pod's 2 cores and grow with the load.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: uhmr-service
spec:
  minReplicas: 1
  maxReplicas: 4
