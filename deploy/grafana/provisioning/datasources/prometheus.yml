# The Prometheus of docker-compose.yml; the dashboard refers to it by uid.
apiVersion: 1
datasources:
  - name: Prometheus
    uid: sesa-prometheus
    type: prometheus
    access: proxy
    url: http://prometheus:9090
    isDefault: true
    editable: false
    jsonData:
      timeInterval: 5s        # the scrape interval of deploy/prometheus/*.yml ($__rate_interval follows it)
