# The two commands of the README: `make run` and `make test`. Both set everything up first.
VENV  := .venv
STAMP := $(VENV)/.installed-$(shell sha1sum pyproject.toml | cut -c1-12)

.PHONY: setup run test prometheus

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
