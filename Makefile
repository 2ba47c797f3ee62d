# Two commands on a fresh clone: `make run` and `make test`.
PY := .venv/bin/python
STAMP := .venv/.installed

.PHONY: install test run lint bench load openapi clean

install: $(STAMP)

# Reinstall only when the pinned requirements or the project metadata change.
$(STAMP): requirements.lock pyproject.toml
	test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.lock
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	touch $(STAMP)

lint: install
	.venv/bin/ruff check planners sim service tests bench

test: install lint
	.venv/bin/pytest

run: install
	.venv/bin/mecaplan serve --host 127.0.0.1 --port 8000

bench: install
	$(PY) -m bench.planning && $(PY) -m bench.mpc && $(PY) -m bench.sim && $(PY) -m bench.paper_fig11

# Load at and beyond capacity, with an abusive client (loopback only; about 5 minutes).
load: install
	$(PY) -m bench.load

openapi: install
	.venv/bin/mecaplan openapi > openapi/openapi.json

clean:
	rm -rf .venv
