# `docker compose up`: runs the product's services from one image (deploy/Dockerfile).
# Host ports bind to 127.0.0.1 only. The services grow with the issues; today the image
# collects the 200 expert episodes the replay server will be seeded with.
name: sesa

x-project: &project
  build:
    context: .
    dockerfile: deploy/Dockerfile
  image: sesa-sac:0.1.0
  volumes:
    - expert-data:/data
    - runs:/runs

services:
  collect-expert:
    <<: *project
    command: ["sesa", "collect-expert", "--out", "/data/expert", "run.dir=/runs"]
    restart: "no"

volumes:
  expert-data:
  runs:
