# One Deployment of one replica per worker identity: each joins under its own name with its own
# token (its key of wavebreak-worker-tokens, and no other). Copy a block to add a worker, with a
# line for it in the Secret's `tokens`.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: worker-0
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: worker
      wavebreak/worker: worker-0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: worker
        wavebreak/worker: worker-0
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
            - --name=worker-0
            - --token-file=/var/run/wavebreak/token/token
          ports:
            - name: health
              containerPort: 8081
          readinessProbe:
            grpc:
              port: 8081
            periodSeconds: 5
          volumeMounts:
            - name: token
              mountPath: /var/run/wavebreak/token
              readOnly: true
          resources:
            requests:
              cpu: "1"
              memory: 256Mi
            limits:
              cpu: "2"
              memory: 1Gi
      volumes:
        - name: token
          secret:
            secretName: wavebreak-worker-tokens
            items:
              - key: worker-0
                path: token
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: worker-1
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: worker
      wavebreak/worker: worker-1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: worker
        wavebreak/worker: worker-1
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
            - --name=worker-1
            - --token-file=/var/run/wavebreak/token/token
          ports:
            - name: health
              containerPort: 8081
          readinessProbe:
            grpc:
              port: 8081
            periodSeconds: 5
          volumeMounts:
            - name: token
              mountPath: /var/run/wavebreak/token
              readOnly: true
          resources:
            requests:
              cpu: "1"
              memory: 256Mi
            limits:
              cpu: "2"
              memory: 1Gi
      volumes:
        - name: token
          secret:
            secretName: wavebreak-worker-tokens
            items:
              - key: worker-1
                path: token
