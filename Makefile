# User commands. Every target sets up what it runs itself (scripts/setup.sh) on first use: the
# main job's environment ($(STAMP)), plus the test tools (dev), synthesis and place and route
# (area) or the model checker (formal) for the targets that run them, each from its lock file
# requirements/<job>.txt.
#   make rtl     generate build/rtl/adrc_core.v and its JSON manifest
#   make cosim   closed-loop RTL + MuJoCo run of the paper's Fig. 9 scenario (SIM=verilator|icarus)
#   make test    lint, then the full test suite (both simulators): the README's and CI's suite
#   make check   the quick tier: lint, then the tests not marked slow (unit tests and one short
#                equality run per simulator); minutes only once the RTL builds are cached
#   make lint    ruff over the tree
#   make soak    long equality runs (10^6 Verilator, 10^5 Icarus ticks) and the full-length
#                Icarus runs of the simulation preset (make test runs shortened prefixes)
#   make formal  every formal property (SymbiYosys from PyPI): build/reports/formal.md
#   make faults  fault injection in closed loop on the board simulation: build/reports/faults.md
#   make fuzz    link fuzz: 10^6 random and mutated frames into the parser on Verilator (FRAMES=,
#                SEED=), judged by a reference from the link format: build/reports/fuzz.json
#   make report  accuracy report (build/reports/accuracy.md)
#   make area    open-tool area estimate (build/reports/area.md)
#   make bench   speed benchmarks (build/reports/bench.md)
#   make bench-native  the native loop against its two parts alone (build/reports/bench_native.md)
#   make test-cpu  make test's suite with each test's CPU seconds (build/reports/test_cpu.jsonl)
#   make bitstream  DE0-Nano build: .sof with Quartus on PATH, else the Quartus project (PROGRAM=1);
#                   BOARD=icebreaker: the open iCE40 UP5K flow (YoWASP tools) to a .bin
#   make gls     gate-level simulation of the synthesised/routed netlists against the model
#                (TICKS=... per netlist, default 10^5) and the board's netlist in the closed
#                loop against the RTL board: build/reports/gls.md
#   make table4 / make table5  the paper's experiments (N=... for a quick look)
#   make robustness  the Table V claim over friction x mass, the tuning search, the manipulator
#                    (N=... trials per cell, default 200; EXECUTOR=dask, SCHEDULER=tcp://...)
#   make margins  the Table V loop's gain/phase margins over b ratio x mass, cross-checked with
#                 the latest robustness map: build/experiments/margins/
#   make tune     the tuner over Table V's mass x friction range, confirmed on the RTL
#                 (N=... RTL trials of the confirmation, default 200): build/experiments/tune/
#   make board-sim  the board design + plant on a serial port (pty; ARGS="--port-kind socket" etc.)
#   make digests  hashes of the core's Verilog (34 configurations), the cosim trace and the Table
#                 IV/V N=20 chunks, compared with tests/fixtures/digests.json (a refactor's proof;
#                 DESIGN=file: that design's Verilog, cosim and table, compared where stored)
#   make docs-figures  make cosim, then its fig9.png copied to docs/ (the README's Fig. 9)
SHELL := /bin/bash
VENV ?= .venv
RUN := scripts/run
STAMP := $(VENV)/.stamp
STAMP_DEV := $(VENV)/.stamp-dev
STAMP_AREA := $(VENV)/.stamp-area
STAMP_FORMAL := $(VENV)/.stamp-formal
PRESET ?= simulation
# DESIGN=file.toml (a design file: python -m gen.design_file --dump FILE writes one) or PRESET=
# on every target that takes a design; the board targets and the tables stay on their own
# preset unless either is given.
DESIGN_ARGS = $(if $(DESIGN),--design $(DESIGN),--preset $(PRESET))
BOARD_DESIGN_ARGS = $(if $(DESIGN),--design $(DESIGN),$(if $(filter command line environment,$(origin PRESET)),--preset $(PRESET)))
SIM ?= verilator
JOBS ?= 2
FRAMES ?= 1000000
SEED ?= 1
# The experiments' executor: EXECUTOR=dask (a LocalCluster), SCHEDULER=tcp://host:8786 (a cluster).
# BATCH=1 runs each chunk in the per-trial loop (the reference) instead of 10 at once.
EXPERIMENT_OPTIONS = $(if $(or $(EXECUTOR),$(SCHEDULER)),--executor $(or $(EXECUTOR),dask)) \
	$(if $(SCHEDULER),--scheduler $(SCHEDULER)) $(if $(BATCH),--batch $(BATCH))

.PHONY: setup rtl cosim lint test test-cpu check soak report area bench bitstream table4 table5 robustness \
	formal fuzz faults board-sim digests docs-figures reduced-plant margins tune gls clean \
	bench-native

$(STAMP): pyproject.toml scripts/setup.sh requirements/build.txt requirements/main.txt
	VENV=$(VENV) scripts/setup.sh main

$(VENV)/.stamp-%: $(STAMP) requirements/%.txt
	VENV=$(VENV) scripts/setup.sh $*

setup: $(STAMP)

rtl: $(STAMP)
	$(RUN) python -m hdl.emit $(DESIGN_ARGS) --out build/rtl

report: $(STAMP)
	$(RUN) python -m gen.report $(DESIGN_ARGS) --out build/reports

area: $(STAMP_AREA)
	$(RUN) python -m boards.area_core $(DESIGN_ARGS) --out build/reports
	$(RUN) python -m boards.area $(BOARD_DESIGN_ARGS)

table4: $(STAMP)
	$(RUN) python -m sim.experiments table4 $(BOARD_DESIGN_ARGS) $(if $(N),--n $(N)) \
		$(if $(VARIANT),--variant $(VARIANT)) \
		$(EXPERIMENT_OPTIONS)

table5: $(STAMP)
	$(RUN) python -m sim.experiments table5 $(BOARD_DESIGN_ARGS) $(if $(N),--n $(N)) \
		$(if $(VARIANT),--variant $(VARIANT)) \
		$(EXPERIMENT_OPTIONS)

robustness: $(STAMP)
	$(RUN) python -m sim.experiments robustness $(BOARD_DESIGN_ARGS) $(if $(N),--n $(N)) \
		$(EXPERIMENT_OPTIONS)

margins: $(STAMP)
	$(RUN) python -m sim.experiments margins $(BOARD_DESIGN_ARGS)

tune: $(STAMP)
	$(RUN) python -m sim.experiments tune $(BOARD_DESIGN_ARGS) $(if $(N),--confirm-n $(N)) \
		$(EXPERIMENT_OPTIONS)

bitstream: $(STAMP) $(if $(BOARD),$(STAMP_AREA))
	$(RUN) python -m boards.build $(if $(BOARD),--board $(BOARD)) $(BOARD_DESIGN_ARGS) $(if $(PROGRAM),--program)

gls: $(STAMP_AREA)
	$(RUN) python -m sim.gls --out build/reports $(if $(TICKS),--ticks $(TICKS))

board-sim: $(STAMP)
	$(RUN) python -m sim.board_sim $(BOARD_DESIGN_ARGS) $(ARGS)

cosim: $(STAMP)
	$(RUN) python -m sim.cosim $(DESIGN_ARGS) --sim $(SIM) --out build/cosim

docs-figures: cosim
	cp build/cosim/fig9.png docs/fig9.png

lint: $(STAMP_DEV)
	$(RUN) ruff check .

test: lint $(STAMP_AREA) $(STAMP_FORMAL)
	$(RUN) python -m pytest -n $(JOBS) -q --durations=25

test-cpu: lint $(STAMP_AREA) $(STAMP_FORMAL)
	mkdir -p build/reports && rm -f build/reports/test_cpu.jsonl
	ADRC_TEST_CPU=$(CURDIR)/build/reports/test_cpu.jsonl $(RUN) python -m pytest -n $(JOBS) -q
	$(RUN) python scripts/test_cpu.py build/reports/test_cpu.jsonl $(if $(BEFORE),--before $(BEFORE))

check: lint $(STAMP_AREA) $(STAMP_FORMAL)
	$(RUN) python -m pytest -n $(JOBS) -q -m "not soak and not slow"

soak: $(STAMP_DEV) $(STAMP_AREA) $(STAMP_FORMAL)
	$(RUN) python -m pytest -q -m soak

formal: $(STAMP_FORMAL)
	$(RUN) python -m hdl.formal $(BOARD_DESIGN_ARGS) --out build/reports

fuzz: $(STAMP)
	$(RUN) python -m sim.rtl.link_fuzz --frames $(FRAMES) --seed $(SEED) --out build/reports

faults: $(STAMP)
	$(RUN) python -m sim.faults $(BOARD_DESIGN_ARGS) --out build/reports

bench: $(STAMP)
	$(RUN) python -m sim.bench --out build/reports

# The native loop against its two parts alone, interleaved rounds: build/reports/bench_native.md.
bench-native: $(STAMP)
	$(RUN) python -m sim.bench --native-only --repeats 15 --out build/reports

digests: $(STAMP)
	$(RUN) python -m sim.digests $(BOARD_DESIGN_ARGS) --out build/digests \
		--compare tests/fixtures/digests.json

# The reduced manipulator against the full one: build/reports/reduced_plant.md (N = Table IV).
N_REDUCED ?= 200
reduced-plant: $(STAMP)
	$(RUN) python -m sim.experiments.reduced_plant --n $(N_REDUCED) --out build/reports/reduced_plant.md

clean:
	rm -rf build
