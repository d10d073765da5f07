# Two commands a newcomer needs: `make demo` and `make test`. Each builds .venv from nothing.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# The console page's map library (Leaflet) comes from npm, pinned by package-lock.json.
WEB       := fleet/console/web
WEB_STAMP := $(WEB)/node_modules/.package-lock.json

.PHONY: demo test test-px4 lint typecheck bench bench-all clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	# An editable install leaves the project's own modules without bytecode (pip compiles only
	# site-packages), and a machine with PYTHONDONTWRITEBYTECODE set never writes it: each of
	# `fleet up`'s processes (2 per UAV) would compile ~1 MB of source at every start. Stale
	# .pyc files are harmless (Python checks the source's mtime and recompiles in memory).
	$(BIN)/python -m compileall -q planner_core fleet agents sim_agents
	touch $(STAMP)

$(WEB_STAMP): $(WEB)/package.json $(WEB)/package-lock.json
	cd $(WEB) && npm ci --no-audit --no-fund --loglevel=error

demo: $(STAMP) $(WEB_STAMP)
	$(BIN)/fleet demo --out-dir out/demo

lint: $(STAMP) $(WEB_STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy planner_core fleet agents sim_agents

test: lint
	$(BIN)/python -m pytest -q --durations=25

# The MAVSDK agent on real PX4 SITL (SIH): needs a PX4 build (PX4_SITL_DIR) and root (each test
# runs PX4 in a network namespace of its own); not part of `make test`. See docs/px4.md.
test-px4: $(STAMP)
	@test -n "$(PX4_SITL_DIR)" || { echo "set PX4_SITL_DIR to a PX4 px4_sitl_default build (docs/px4.md)"; exit 2; }
	PX4_SITL_DIR="$(PX4_SITL_DIR)" $(BIN)/python -m pytest -q -s tests/px4

bench: $(STAMP)
	$(BIN)/python -m benchmarks.bench_planner

# Every benchmark (about 30 minutes on 2 cores); numbers go in docs/benchmarks.md.
bench-all: bench
	$(BIN)/python -m benchmarks.bench_mapservice
	$(BIN)/python -m benchmarks.bench_planner_agent --agents 1 20
	$(BIN)/python -m benchmarks.bench_fleet --uavs 20 50
	$(BIN)/python -m benchmarks.bench_allocation
	$(BIN)/python -m benchmarks.bench_console --uavs 50 --rate-hz 5

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
