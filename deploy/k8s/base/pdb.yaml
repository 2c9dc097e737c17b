---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: dronedar
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: dronedar
