# casterbrake — developer entry points. Everything runs inside a local venv that the
# first target creates, so a fresh machine needs only python3 (≥ 3.11) and make.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: help setup test test-realtime flake-check lint bench sweep sweep-full sweep-ci run calibrate figures clean install-service

help:
	@echo "make run    set up, run the paper's experiments on the simulated robot, print a table,"
	@echo "            commission it (make calibrate), then the real-time firmware loop for 10 s"
	@echo "make calibrate  commission the simulated robot (random true parameters, seed 1):"
	@echo "            every calibration step, then show and verify (out/calibration.toml)"
	@echo "make test   set up and run the test suite (deterministic: what CI runs)"
	@echo "make test-realtime  the tests whose verdict depends on the machine's timing (real-time"
	@echo "            loop, wall-clock bounds; marked realtime, not in make test; in make bench)"
	@echo "make flake-check  make test 10 times on a clean clone beside a busy loop on every core"
	@echo "make lint   ruff over the tree, mypy over the packages (strict for control and hal)"
	@echo "make bench  benchmarks: allocation (ours vs lsq_linear, OSQP, naive numpy), simulation,"
	@echo "            the firmware cycle split (read / update / write / overhead), the real-time"
	@echo "            loop vs a bare loop, the MCAP log and live stream on vs off and 60 s through"
	@echo "            the bridge, then make test-realtime"
	@echo "make sweep  Monte Carlo sweeps, 50 randomized runs of each family (path, avoid, slope;"
	@echo "            out/sweeps/<family>), the tuning tables, the 20-seed commissioning acceptance"
	@echo "make sweep-full  the README's figures: 500 runs of each family (about 35 min on 2 cores)"
	@echo "make figures  re-draw docs/figures from runs through the firmware on the simulated robot"
	@echo "make install-service  install the firmware as a systemd service (PREFIX, DESTDIR)"

$(STAMP): pyproject.toml
	$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "casterbrake needs Python >= 3.11"'
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,tools,cluster]'
	touch $(STAMP)

setup: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

# the tests marked `realtime` (docs/testing.md#real-time-tests): their verdict depends on how
# busy the machine is, so they run on a quiet machine or a real-time target, never in CI
test-realtime: $(STAMP)
	$(PY) -m pytest -q -m realtime

# the default suite N times on a clean clone of HEAD, a CPU-bound process on every core
FLAKE_RUNS ?= 10
flake-check: $(STAMP)
	$(PY) benchmarks/flake_check.py --runs $(FLAKE_RUNS)

# static checks: ruff over the whole tree, mypy over the packages (strict for control and
# hal, see pyproject.toml); both run, and either failing fails the target. The tools come
# from the `lint` extra, installed into the venv on first use.
LINT_STAMP := $(VENV)/.installed-lint
$(LINT_STAMP): $(STAMP)
	$(PY) -m pip install --quiet -e '.[lint]'
	touch $(LINT_STAMP)

lint: $(LINT_STAMP)
	status=0; \
	$(VENV)/bin/ruff check . || status=1; \
	$(VENV)/bin/mypy control hal drivers firmware_py tools || status=1; \
	exit $$status

# each benchmark prints PASS/FAIL per target; `-` lets the others run after a miss
bench: $(STAMP)
	-$(PY) benchmarks/bench_allocation.py
	-$(PY) benchmarks/bench_sim.py
	-$(PY) benchmarks/bench_firmware.py
	-$(PY) benchmarks/bench_loop.py
	-$(PY) benchmarks/bench_live.py
	-$(PY) benchmarks/fault_detection.py
	-$(MAKE) --no-print-directory test-realtime

# longer measurement runs through the firmware on the simulated robot: the Monte Carlo
# sweeps (docs/simulation.md), the tuning tables of docs/tuning.md and the commissioning
# acceptance of docs/calibration.md (20 seeds)
SWEEP_RUNS ?= 50
SWEEP_JOBS ?= 2
SWEEP_OUT  ?= out/sweeps
sweep: $(STAMP)
	for family in path avoid slope; do \
		$(VENV)/bin/casterbrake sim --sweep $(SWEEP_RUNS) --family $$family --jobs $(SWEEP_JOBS) \
			--out $(SWEEP_OUT)/$$family || exit 1; \
	done
	$(PY) benchmarks/tuning_tables.py
	$(PY) benchmarks/calibration_acceptance.py --seeds 1-20
	$(PY) benchmarks/realtime_runs.py --runs 20 --duration 10

sweep-full: $(STAMP)
	$(MAKE) --no-print-directory sweep SWEEP_RUNS=500

# what CI runs after the tests: a 10-run sweep of each family, no figures (it must run
# clean through the firmware; the success figures are the full sweeps')
sweep-ci: $(STAMP)
	for family in path avoid slope; do \
		$(VENV)/bin/casterbrake sim --sweep 10 --family $$family --jobs 2 --no-figures \
			--out out/sweep-ci/$$family || exit 1; \
	done

CAL_FILE ?= out/calibration.toml
calibrate: $(STAMP)
	rm -f $(CAL_FILE)
	for step in ft-bias encoders pivot-zero brake-curve show verify; do \
		$(VENV)/bin/casterbrake calibrate $$step --yes --file $(CAL_FILE) --sim-truth-seed 1 || exit 1; \
	done

run: $(STAMP)
	$(VENV)/bin/casterbrake sim --suite
	@echo
	@echo "commissioning the simulated robot (casterbrake calibrate, random true parameters):"
	$(MAKE) --no-print-directory calibrate
	@echo
	@echo "the firmware's real 1 kHz loop for 10 s on the simulated robot (casterbrake run):"
	$(VENV)/bin/casterbrake run --duration 10

# The figures in docs/figures, re-drawn from runs through the firmware on the simulated robot
FIG := out/figures
figures: $(STAMP)
	$(VENV)/bin/casterbrake sim --suite --out $(FIG)
	$(VENV)/bin/casterbrake sim --scenario avoid --set controller.avoid.gain=8 \
		--set controller.avoid.inflation_m=0 --out $(FIG)/avoid_paper_gain
	cp $(FIG)/path/fig11_path.png docs/figures/path.png
	cp $(FIG)/path/feasible_set.png docs/figures/feasible_set_path.png
	cp $(FIG)/path_nobrakes/fig11_path.png docs/figures/path_nobrakes.png
	cp $(FIG)/avoid/fig14_avoid.png docs/figures/avoid.png
	cp $(FIG)/avoid_nobrakes/fig14_avoid.png docs/figures/avoid_nobrakes.png
	cp $(FIG)/avoid_paper_gain/fig14_avoid.png docs/figures/avoid_paper_gain.png
	cp $(FIG)/avoid_dead_ahead/fig14_avoid.png docs/figures/avoid_dead_ahead.png

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis

# Install the firmware as a systemd service: a venv under $(PREFIX), the unit, and the
# default config in /etc/casterbrake (kept if one is there). DESTDIR stages it elsewhere.
PREFIX  ?= /opt/casterbrake
DESTDIR ?=
install-service:
	mkdir -p $(DESTDIR)$(PREFIX)
	cp -r README.md docs pyproject.toml control hal drivers firmware_py tools $(DESTDIR)$(PREFIX)/
	$(PYTHON) -m venv $(DESTDIR)$(PREFIX)/.venv
	$(DESTDIR)$(PREFIX)/.venv/bin/pip install --quiet '$(DESTDIR)$(PREFIX)$(if $(NO_BRIDGE),,[tools])'
	install -D -m 0644 systemd/casterbrake.service $(DESTDIR)/etc/systemd/system/casterbrake.service
	install -D -m 0644 systemd/casterbrake-bridge.service $(DESTDIR)/etc/systemd/system/casterbrake-bridge.service
	install -D -m 0644 systemd/99-casterbrake.rules $(DESTDIR)/etc/udev/rules.d/99-casterbrake.rules
	# the robot's config: the hardware template (never the simulator's), kept if present
	test -e $(DESTDIR)/etc/casterbrake/robot.toml || \
		install -D -m 0644 systemd/robot.toml $(DESTDIR)/etc/casterbrake/robot.toml
	@if [ -z "$(DESTDIR)" ] && ! getent group casterbrake >/dev/null; then groupadd --system casterbrake; fi
	@if [ -z "$(DESTDIR)" ] && command -v udevadm >/dev/null; then udevadm control --reload 2>/dev/null || true; fi
	@if [ -z "$(DESTDIR)" ] && command -v systemctl >/dev/null && systemctl daemon-reload 2>/dev/null; then \
		echo "installed; start with: systemctl enable --now casterbrake"; \
	else echo "installed under $(DESTDIR)$(PREFIX) (systemd not reloaded)"; fi
