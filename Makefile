# make test  - set up .venv if needed, (re)install magp_ros, run the whole test suite
# make demo  - set up likewise, then run the replay on the shipped sample bag
# make bench - set up likewise, then run the benchmarks (bench/run_all.py)
# make soak  - set up likewise, then soak magp_node for 20 min (SOAK_ARGS="--minutes 5" for less)
# make weights - retrain the shipped weights from scratch (~3.5 h on 2 cores, then ~55 min)
#
# The venv is the install prefix: pip installs the package into it for real
# (not editable) each run, so .venv holds share/ament_index/.../magp_ros,
# share/magp_ros/package.xml and lib/magp_ros/<exe>, as a colcon install would.

# The ROS 2 wheels are built for CPython 3.11.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
REQS_STAMP := $(VENV)/.magp_requirements.stamp
# Several people may run make in one checkout; serialise writes to .venv.
LOCKED := $(if $(shell command -v flock),flock $(VENV)/.magp_install.lock)

# Environment of every command below (and of the processes tests start).
export AMENT_PREFIX_PATH := $(abspath $(VENV))$(if $(AMENT_PREFIX_PATH),:$(AMENT_PREFIX_PATH))
export RMW_IMPLEMENTATION := rmw_fastrtps_cpp
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
unexport ROS_LOCALHOST_ONLY

PYTEST_ARGS ?=

.PHONY: all install test demo bench soak weights clean

all: test

$(PY):
	$(PYTHON) -m venv $(VENV)

# requirements-fleet.txt (Ray, for magp_replay --ray) and requirements-eval.txt (the real
# stereo pair magp_eval reports on) are not needed at run time, but their tests need them, so
# the venv the tests run in has them.
$(REQS_STAMP): requirements.txt requirements-fleet.txt requirements-eval.txt | $(PY)
	$(LOCKED) $(PY) -m pip install -r requirements.txt -r requirements-fleet.txt -r requirements-eval.txt
	touch $@

# Quick (a few seconds), so always redone: the prefix never lags the source.
# build/lib is cleared so files deleted from the source tree don't linger in
# the wheel.
install: $(REQS_STAMP)
	$(LOCKED) sh -c 'rm -rf build/lib build/bdist.* build/pip_launchers && \
		$(PY) -m pip install --quiet --no-deps --no-build-isolation --force-reinstall .'

test: install
	$(PY) -m pytest -q $(PYTEST_ARGS)

demo: install
	$(VENV)/lib/magp_ros/magp_replay bags/tabletop_rgbd_2cam -o out/tabletop_demo --eval --overwrite \
		--preview out/tabletop_demo.png

# Benchmark-only dependencies (the peer model); --no-deps so none of them can pull another
# torch: requirements-bench.txt lists every package the benchmarks need.
BENCH_STAMP := $(VENV)/.magp_bench_requirements.stamp
BENCH_ARGS ?=

$(BENCH_STAMP): requirements-bench.txt $(REQS_STAMP)
	$(LOCKED) $(PY) -m pip install --no-deps -r requirements-bench.txt
	touch $@

bench: install $(BENCH_STAMP)
	$(PY) bench/run_all.py $(BENCH_ARGS)

SOAK_ARGS ?=
soak: install
	$(PY) bench/soak.py $(SOAK_ARGS)

# Reproduce the shipped weights: the network's three phases (about 3.5 h on 2 cores), then the
# monocular shape prior (magp_ros/engine/mono.py): 3000 steps (about 55 min on one core), then a
# second run resumed from them with a 6600-step schedule (its learning rate restarts at 1.1e-3),
# stopped at step 6400 where the rate is 5e-6 (about 75 min more), then a third resumed with a
# 10600-step schedule (restarting at 6.7e-4), stopped at step 10400 (about 78 min more).
# Phase 3 starts from phase 2's weights with a fresh optimiser; its first 400 steps ran with
# a 2600-step schedule, the rest with 2100 (the run was resized to fit its time budget).
WEIGHTS_RUN ?= runs/magp
weights: install
	$(VENV)/lib/magp_ros/magp_train --config magp_ros/weights/train_config.yaml --out $(WEIGHTS_RUN) --stop-step 1836
	$(VENV)/lib/magp_ros/magp_train --config magp_ros/weights/train_phase2.yaml --out $(WEIGHTS_RUN) \
		--resume $(WEIGHTS_RUN)/last.pt --stop-step 4070 --export $(WEIGHTS_RUN)/magp.safetensors
	$(VENV)/lib/magp_ros/magp_train --config magp_ros/weights/train_phase3.yaml --out $(WEIGHTS_RUN)/phase3 \
		--init $(WEIGHTS_RUN)/magp.safetensors --steps 2600 --stop-step 400
	$(VENV)/lib/magp_ros/magp_train --config magp_ros/weights/train_phase3.yaml --out $(WEIGHTS_RUN)/phase3 \
		--resume $(WEIGHTS_RUN)/phase3/last.pt --stop-step 1600 --export $(WEIGHTS_RUN)/phase3/magp.safetensors
	$(VENV)/lib/magp_ros/magp_train_mono --out $(WEIGHTS_RUN)/mono --steps 3000 --threads 1 \
		--export $(WEIGHTS_RUN)/mono/mono.safetensors
	$(VENV)/lib/magp_ros/magp_train_mono --out $(WEIGHTS_RUN)/mono --resume $(WEIGHTS_RUN)/mono/last.pt \
		--steps 6600 --stop-step 6400 --threads 1 --export $(WEIGHTS_RUN)/mono/mono.safetensors
	$(VENV)/lib/magp_ros/magp_train_mono --out $(WEIGHTS_RUN)/mono --resume $(WEIGHTS_RUN)/mono/last.pt \
		--steps 10600 --stop-step 10400 --threads 1 --export $(WEIGHTS_RUN)/mono/mono.safetensors

clean:
	rm -rf build/lib build/bdist.* build/pip_launchers magp_ros.egg-info
