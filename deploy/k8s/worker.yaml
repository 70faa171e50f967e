# The workers: stateless, so a Deployment; scale it freely (`kubectl scale deploy/worker --replicas=32`).
# A worker reports SERVING on its own gRPC health port once it has joined the learner.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: worker
spec:
  replicas: 4
  selector:
    matchLabels:
      app.kubernetes.io/name: worker
  template:
    metadata:
      labels:
        app.kubernetes.io/name: worker
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
      terminationGracePeriodSeconds: 15
      containers:
        - name: worker
          image: wavebreak
          imagePullPolicy: IfNotPresent
          command: ["/usr/local/bin/worker"]
          args:
            - --connect=http://learner:50051
            - --envs=64
            - --health-listen=0.0.0.0:8081
          env:
            - name: WAVEBREAK_TOKEN
              valueFrom:
                secretKeyRef:
                  name: wavebreak-token
                  key: token
            - name: WAVEBREAK_WORKER_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
          ports:
            - name: health
              containerPort: 8081
          readinessProbe:
            grpc:
              port: 8081
            periodSeconds: 5
          resources:
            requests:
              cpu: "1"
              memory: 256Mi
            limits:
              cpu: "2"
              memory: 1Gi
