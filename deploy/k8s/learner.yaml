# The learner: exactly one replica (it owns the policy), with its run directory on a persistent
# volume so a restarted pod resumes from its newest good checkpoint.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: learner
spec:
  serviceName: learner-headless
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: learner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: learner
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        fsGroup: 65532
      containers:
        - name: learner
          image: wavebreak
          imagePullPolicy: IfNotPresent
          args:
            - train
            - --config=/etc/wavebreak/train.toml
            - --listen=0.0.0.0:50051
            - --dashboard=0.0.0.0:8080
            - --local-workers=0
            - --run-dir=/runs/k8s
            - --resume
            - --log-format=json
          env:
            - name: WAVEBREAK_TOKEN
              valueFrom:
                secretKeyRef:
                  name: wavebreak-token
                  key: token
          ports:
            - name: grpc
              containerPort: 50051
            - name: dashboard
              containerPort: 8080
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
          livenessProbe:
            httpGet:
              path: /healthz
              port: dashboard
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              memory: 8Gi
          volumeMounts:
            - name: runs
              mountPath: /runs
            - name: config
              mountPath: /etc/wavebreak
              readOnly: true
      volumes:
        - name: config
          configMap:
            name: wavebreak-train
  volumeClaimTemplates:
    - metadata:
        name: runs
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 10Gi
