---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: dronedar
  labels:
    app.kubernetes.io/name: dronedar
spec:
  replicas: 2
  revisionHistoryLimit: 5
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: dronedar
  template:
    metadata:
      labels:
        app.kubernetes.io/name: dronedar
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9090"
        prometheus.io/path: /metrics
    spec:
      # Longer than drain_timeout_s so admitted requests finish after SIGTERM.
      terminationGracePeriodSeconds: 30
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: dronedar
          image: dronedar:cpu
          imagePullPolicy: IfNotPresent
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: metrics
              containerPort: 9090
              protocol: TCP
          env:
            - name: DRONEDAR_CONFIG
              value: /etc/dronedar/server.toml
          # cpu 2: what `make bench` measured on (and intra_threads = 2 in
          # the ConfigMap); the sizing block of docs/OPERATIONS.md gives the
          # crops/s it buys. memory: the shipped model's process peaked at
          # 351 MiB under 10x overload with its load clients inside it (make
          # bench, "Overload"); the limit adds the decoded-frame budget
          # (limits.max_decoded_bytes_in_flight, 768 MiB) and messages in
          # flight. The paper ResNet-18 peaked at 904 MiB: give it 1Gi/3Gi.
          resources:
            requests:
              cpu: "2"
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 2Gi
          # Native gRPC probes against grpc.health.v1: NOT_SERVING while the
          # model loads and warms up, and again while draining.
          startupProbe:
            grpc:
              port: 50051
            periodSeconds: 2
            failureThreshold: 60
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            failureThreshold: 3
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: config
              mountPath: /etc/dronedar
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: config
          configMap:
            name: dronedar-config
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
