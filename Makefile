# Set-up is two commands: `make demo` (venv, install, main job) and `make test`.
VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
OUT    ?= results

.PHONY: demo test gate lint format clean venv

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

# The main job on the embedded defaults: the polar of the paper's boat, the Brest Gulf
# mission and its default campaign.
demo: $(STAMP)
	$(VENV)/bin/sailverify polar --wind-speed 1 --out $(OUT)/polar/polar.csv --plot $(OUT)/polar/polar.png
	$(VENV)/bin/sailverify mission check campaigns/brest_gulf/mission.toml
	$(VENV)/bin/sailverify mission show campaigns/brest_gulf/mission.toml --out $(OUT)/brest_gulf/mission.png
	$(VENV)/bin/sailverify run campaigns/brest_gulf/campaign.toml --out $(OUT)/brest_gulf/campaign --force
	$(VENV)/bin/sailverify report $(OUT)/brest_gulf/campaign

# The suite's processes (both workers, the CLI and server subprocesses, Ray's workers)
# share one persistent XLA cache: the same mission shapes compile once per suite, and
# the small programs of the eager steps too (JAX's default keeps only compiles over 1 s).
test: $(STAMP)
	JAX_COMPILATION_CACHE_DIR=$${JAX_COMPILATION_CACHE_DIR:-$(CURDIR)/.cache/jax} \
	JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0 \
		$(PY) -m pytest -q -n 2 --dist loadgroup --durations=30

# The project judged by its own tool: the shipped designed missions audited (printed, not
# gating: see the README for what the audit still finds), and a small fixed-seed campaign
# of the designed Brest Gulf mission gated against regressions (see ci.toml), with a
# Fisher exact test against the committed baseline results of the same campaign
# (ci-baseline/).
gate: $(STAMP)
	-$(VENV)/bin/sailverify audit campaigns/lake_tycolo/mission.toml --no-sweep --out $(OUT)/audit-lake
	-$(VENV)/bin/sailverify audit campaigns/brest_gulf/mission.toml --no-sweep --out $(OUT)/audit-brest
	$(VENV)/bin/sailverify run campaigns/brest_gulf/ci.toml --out $(OUT)/ci-gate --force --quiet
	$(VENV)/bin/sailverify gate $(OUT)/ci-gate --baseline campaigns/brest_gulf/ci-baseline

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .cache
