apiVersion: v1
kind: Service
metadata:
  name: learner
spec:
  selector:
    app.kubernetes.io/name: learner
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
    - name: dashboard
      port: 8080
      targetPort: dashboard
