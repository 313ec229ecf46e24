# One entry point for people and CI. `make demo` and `make test` each set up what they need.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup demo test bench browser clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# The CPU build from local disk; an unpinned torch would pull a multi-GB CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[test]"
	touch $(STAMP)

demo: setup
	$(VENV)/bin/fewshotgait run --suite quick

# The tests also cover --executor ray, so they install the [ray] extra.
$(VENV)/.ray: $(STAMP)
	$(PY) -m pip install -q -e ".[test,ray]"
	touch $@

test: setup $(VENV)/.ray
	$(PY) -m pytest -q

# The headless browser the HTML report test renders with (Debian/Ubuntu; .ci/run does the same).
browser:
	command -v chromium >/dev/null || { apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y chromium; }

clean:
	rm -rf $(VENV) build *.egg-info
