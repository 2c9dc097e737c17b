---
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: dronedar
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: dronedar
  minReplicas: 2
  maxReplicas: 10
  metrics:
    # Inference is CPU-bound on the CPU image: CPU tracks load closely.
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
