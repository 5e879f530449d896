# Everything goes through .venv; a fresh machine needs only python3.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-long benchmark soak soak-ci chaos fuzz-long clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@# the Rerun web-viewer test renders in Debian's chromium; it skips where chromium cannot be installed
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) ; } || \
		echo "chromium not installed: the browser test will be skipped"
	touch $(STAMP)

# The paper's river-trial campaign (2/7/20 °/s) on the virtual bench, legs shortened to 2 h,
# into a run directory of its own (a run never writes into another's).
DEMO_DIR := runs/demo-$(shell date -u +%Y%m%d-%H%M%S)
demo: $(STAMP)
	$(VENV)/bin/bench run bench/campaigns/paper-experiment.toml --virtual --duration-override 2h -o $(DEMO_DIR)
	@echo "review the logs: $(VENV)/bin/bench view $(DEMO_DIR)/leg1.mcap $(DEMO_DIR)/leg2.mcap $(DEMO_DIR)/leg3.mcap"
	@echo "report:          $(VENV)/bin/bench report $(DEMO_DIR)"

test: $(STAMP)
	$(PY) -m pytest -q

# the real-time runs of a minute or more that `make test` leaves out (kill -9 in hardware mode, the soak)
test-long: $(STAMP)
	$(PY) -m pytest -q -m long_realtime

# every benchmark -> benchmarks/RESULTS.md (reuses a 30-minute soak result when there is one)
benchmark: $(STAMP)
	$(PY) benchmarks/report.py $(if $(wildcard benchmarks/soak-30min.json),--soak-json benchmarks/soak-30min.json)

# 30 minutes real time: standalone emulators at 1000 Hz against the bench through the real drivers
soak: $(STAMP)
	$(PY) benchmarks/soak.py --minutes 30 | tee benchmarks/soak-30min.json

soak-ci: $(STAMP)
	$(PY) benchmarks/soak.py --minutes 2 --json

# >= 1000 random fault schedules (and some kill -9 + resume) against the record's invariants -> benchmarks/CHAOS.md
chaos: $(STAMP)
	$(PY) benchmarks/chaos.py --schedules 1000 --kill-schedules 12

# 1e5 cases per fuzz target, one process each (several hours on 2 cores) -> benchmarks/FUZZ.md.
# Some targets: make fuzz-long FUZZ_TARGETS=test_nmea_reader_never_raises_and_counts_every_line,...
fuzz-long: $(STAMP)
	$(PY) benchmarks/fuzz_long.py $(if $(FUZZ_TARGETS),--only $(FUZZ_TARGETS))

clean:
	rm -rf $(VENV) build *.egg-info
