# Loads deploy/grafana/dashboards/ (mounted at /var/lib/grafana/dashboards by docker-compose.yml).
apiVersion: 1
providers:
  - name: sesa
    folder: SESA-SAC
    type: file
    disableDeletion: true
    allowUiUpdates: false
    options:
      path: /var/lib/grafana/dashboards
