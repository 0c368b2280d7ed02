# Runtime environment of `ray job submit` (README, "On a Ray cluster"). The code travels with
# --working-dir .; the packages are the cluster's own (the image of deploy/ray/cluster.yaml
# installs the project's pins), so nothing is installed at job start. What the job makes
# (runs/, data/) and the local virtualenv stay behind.
excludes:
  - .git
  - .venv
  - runs
  - data
  - "*.egg-info"
  - __pycache__
env_vars:
  OMP_WAIT_POLICY: PASSIVE      # as `python -m services.depth`: idle OpenMP workers yield their cores
  PYTHONUNBUFFERED: "1"
