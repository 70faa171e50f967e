# The StatefulSet's governing Service (its serviceName): headless, so the pod gets the stable DNS
# name learner-0.learner-headless. Clients use the `learner` Service (learner-service.yaml).
apiVersion: v1
kind: Service
metadata:
  name: learner-headless
spec:
  clusterIP: None
  publishNotReadyAddresses: true
  selector:
    app.kubernetes.io/name: learner
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
