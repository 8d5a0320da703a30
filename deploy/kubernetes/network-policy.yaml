# Who may talk to whom: the router takes zenoh (TLS, 7447) from the learner and the actors and
# nothing else; the learner and the actors reach the router and the cluster's DNS, and nothing else.
# Everything else to or from these pods is denied (a NetworkPolicy that selects a pod denies what it
# does not allow), so a compromised actor can reach no other service of the cluster.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: valex-router
spec:
  podSelector: { matchLabels: { app: valex-router } }
  policyTypes: [Ingress, Egress]
  ingress:
    - from:
        - podSelector: { matchExpressions: [{ key: app, operator: In, values: [valex-learner, valex-actor] }] }
      ports: [{ protocol: TCP, port: 7447 }]
  egress: []
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: valex-clients
spec:
  podSelector: { matchExpressions: [{ key: app, operator: In, values: [valex-learner, valex-actor] }] }
  policyTypes: [Ingress, Egress]
  ingress: []
  egress:
    - to:
        - podSelector: { matchLabels: { app: valex-router } }
      ports: [{ protocol: TCP, port: 7447 }]
    - to:
        - namespaceSelector: { matchLabels: { kubernetes.io/metadata.name: kube-system } }
          podSelector: { matchLabels: { k8s-app: kube-dns } }
      ports: [{ protocol: UDP, port: 53 }, { protocol: TCP, port: 53 }]
