# The two commands of the README: `make run` and `make test`. Both set everything up first.
VENV  := .venv
STAMP := $(VENV)/.installed-$(shell sha1sum pyproject.toml | cut -c1-12)

.PHONY: setup run test prometheus variants variants-seed

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install --disable-pip-version-check -q -e '.[test]'
	rm -f $(VENV)/.installed-*
	touch $(STAMP)

setup: $(STAMP)

# The main job on its embedded default: one local machine, nothing else to start
# (a local Ray node and a Zenoh router on 127.0.0.1; the CPU preset trains for 60 minutes).
run: setup
	$(VENV)/bin/sesa train

# The deploy tests run a real Prometheus and promtool: Debian's package, installed when missing.
SUDO := $(if $(filter 0,$(shell id -u)),,sudo)
prometheus:
	@if ! command -v promtool >/dev/null || ! command -v prometheus >/dev/null; then \
		$(SUDO) apt-get update && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y --no-install-recommends prometheus; \
	fi

test: setup prometheus
	$(VENV)/bin/python -m pytest

# The paper's comparison on this machine: the two SAC baselines, VARIANT_MINUTES each, one after
# another (each run wants both cores), against the SESA-SAC run in docs/training/cpu-default.
# Each run's config, curves and summary go to docs/training/cpu-<variant>/, and one figure of all
# three to docs/training/variants.png (with variants.csv).
VARIANT_MINUTES ?= 20
variants: setup
	set -e; mkdir -p runs; for v in sac sac_norm; do \
		n=cpu-$$(echo $$v | tr _ -); mkdir -p docs/training/$$n; \
		$(VENV)/bin/sesa train run.name=$$n learner.variant=$$v train.max_minutes=$(VARIANT_MINUTES) > runs/$$n.out; \
		tail -1 runs/$$n.out > docs/training/$$n/summary.json; \
		cp runs/$$n/config.yaml runs/$$n/eval.csv runs/$$n/*.png docs/training/$$n/; \
	done
	$(VENV)/bin/sesa compare docs/training/cpu-default docs/training/cpu-sac docs/training/cpu-sac-norm \
		--out docs/training/variants

# Another seed of the same comparison: all three variants, VARIANT_MINUTES each, run.seed=SEED
# (the sim scenes, the networks' initial weights, replay sampling, and the expert episodes,
# collected once into data/expert-default-s<SEED>), into docs/training/cpu-<variant>-s<SEED>/ and
# docs/training/variants-s<SEED>.png.
SEED ?= 1
variants-seed: setup
	set -e; mkdir -p runs; for v in sesa sac sac_norm; do \
		n=cpu-$$(echo $$v | tr _ -)-s$(SEED); mkdir -p docs/training/$$n; \
		$(VENV)/bin/sesa train run.name=$$n run.seed=$(SEED) learner.variant=$$v \
			replay.expert_dir=data/expert-default-s$(SEED) train.max_minutes=$(VARIANT_MINUTES) > runs/$$n.out; \
		tail -1 runs/$$n.out > docs/training/$$n/summary.json; \
		cp runs/$$n/config.yaml runs/$$n/eval.csv runs/$$n/*.png docs/training/$$n/; \
	done
	$(VENV)/bin/sesa compare docs/training/cpu-sesa-s$(SEED) docs/training/cpu-sac-s$(SEED) \
		docs/training/cpu-sac-norm-s$(SEED) --out docs/training/variants-s$(SEED)
