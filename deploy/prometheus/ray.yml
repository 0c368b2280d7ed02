# Prometheus for `sesa train` (embedded, or on a Ray cluster): every process of a run writes a
# file_sd target file into metrics.sd_dir (default <run.dir>/prometheus, here the repository's
# runs/prometheus; relative paths are read from this file's folder). Restarted or added actors
# rewrite or add their file and are picked up without editing this configuration; several runs
# under one run.dir share the folder, each series labelled with its run:
#   prometheus --config.file=deploy/prometheus/ray.yml --web.listen-address=127.0.0.1:9090
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: sesa
    # The processes label their own series with run, service and instance (common/metrics.py); keep those.
    honor_labels: true
    file_sd_configs:
      - files: ["../../runs/prometheus/*.json"]
        refresh_interval: 30s   # besides watching the folder
