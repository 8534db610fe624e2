# One GPU per pod (one process, one batcher per GPU), on GPU nodes only.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: uhmr-service
spec:
  template:
    spec:
      # The label NVIDIA's GPU feature discovery (GPU operator) puts on GPU nodes; clusters
      # label their GPU pools differently (e.g. cloud.google.com/gke-accelerator on GKE), so
      # adjust it to yours.
      nodeSelector:
        nvidia.com/gpu.present: "true"
      # GPU node pools are commonly tainted so that other pods stay off them.
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: uhmr
          env:
            # As docker-compose.yml's uhmr-gpu: the driver libraries the NVIDIA runtime mounts.
            - name: NVIDIA_DRIVER_CAPABILITIES
              value: compute,utility
          resources:
            # CPU stays at 2 cores: decoding, detection and cropping still run on the CPU.
            # Memory is not measured for CUDA: the CUDA runtime, cuBLAS and cuDNN add host
            # memory to the CPU figures (deployment.yaml), hence twice the CPU variant's values.
            # Check with `kubectl top pod` and adjust.
            requests:
              memory: 2560Mi
              nvidia.com/gpu: 1
            limits:
              memory: 4Gi
              nvidia.com/gpu: 1
