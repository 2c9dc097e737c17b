---
# gRPC runs over long-lived HTTP/2 connections: a ClusterIP Service balances
# connections, not requests, so one busy client sticks to one pod. This
# Service is headless (clusterIP: None) so clients that resolve DNS and
# balance per request (gRPC's round_robin policy) see every pod; behind a
# mesh or an L7 proxy (Envoy, Linkerd, Istio) a normal ClusterIP works too.
apiVersion: v1
kind: Service
metadata:
  name: dronedar
  labels:
    app.kubernetes.io/name: dronedar
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: dronedar
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
    - name: metrics
      port: 9090
      targetPort: metrics
      protocol: TCP
