# cdpr_fk — bootstrap, tests, demo, benchmarks. Everything runs from .venv/.
SHELL := /bin/bash
PYTHON_BOOT := $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: venv kernels test demo bench recordings check-recordings calibrate-demo bench-calibration clean-ws

venv: $(STAMP)

$(PY):
	$(PYTHON_BOOT) -m venv $(VENV)

$(STAMP): $(PY) requirements.txt cdpr_fk/setup.py cdpr_msgs_py/setup.py
	$(PY) -m pip install -r requirements.txt
	$(PY) -m pip install -e cdpr_msgs_py -e cdpr_fk
	touch $(STAMP)

# Compile the numba kernels (~20 s after a change of their source, < 1 s
# otherwise) before any node starts, so no test waits for a compiler.
kernels: venv
	@$(PY) -c "from cdpr_fk.solvers import warm_up; print(f'numba kernels ready in {warm_up():.1f} s')"

test: kernels
	$(PY) -m pytest

demo: kernels
	$(PY) -m cdpr_fk.demo

# The moving platform (issue 15, docs/dynamics_estimator.md): the mid-swing recording (IMU,
# encoder noise) with a robot file 10 % off in inertia and 50 % in damping, through fk_node's
# rigid_body estimator; replayed at half speed (same stamps, same estimates) so that
# compare_node keeps up on a small machine.
.PHONY: demo-moving
demo-moving: kernels
	$(PY) -m cdpr_fk.demo --bag recordings/craft_like_4c_moving_midswing.mcap \
	  --robot recordings/craft_like_4c_moving_midswing_mismatched_robot.yaml --rate 0.5 \
	  --report-dir reports/demo_moving \
	  --topics /cdpr/imu /cdpr/joint_states /laser_tracker/pose /laser_tracker/twist \
	  /load_cells/tensions

# Every benchmark, results (with the command that made them) into bench/results/;
# the pulley robot's into bench/results/pulley/. About 27 min on 2 cores before the
# rigid-body, fusion and UNIBO-like runs were added (not timed as a whole since); the
# results it does not make are listed in docs/results.md.
PULLEY_ROBOT := cdpr_fk/cdpr_fk/robots/craft_like_4c_pulley.yaml
bench: kernels
	$(PY) bench/paper_spiral.py
	$(PY) bench/paper_spiral.py --robot $(PULLEY_ROBOT) --out bench/results/pulley
	$(PY) bench/node_rate.py
	$(PY) bench/node_rate.py --robot craft_like_4c_pulley --rates 1000 --soak-messages 0 --out bench/results/pulley
	$(PY) bench/node_rate.py --covariance-only --seconds 20
	$(PY) bench/covariance.py
	$(PY) bench/ignore_pulleys.py
	$(PY) bench/calibration.py --sizes 600 10000 --repeats 3
	$(PY) bench/fk_call_cost.py --breakdown | tee bench/results/fk_call_cost.txt
	$(PY) bench/fk_batch.py
	$(PY) bench/static_fk_on_moving.py
	$(PY) bench/rigid_body_on_moving.py
	$(PY) bench/estimator_cost.py
	$(PY) bench/node_rate.py --rigid-body --seconds 10
	$(PY) bench/fusion_cost.py --repeats 3 --waypoints 2000
	$(PY) bench/node_rate.py --fusion-only --seconds 10
	$(PY) bench/uacdpr_before.py
	$(PY) bench/uacdpr_before.py --fusion

# Regenerate the bundled simulated recordings from their sidecars' commands and note
# this machine's numerics in recordings/numerics.yaml (same bytes where they match,
# same decoded values within 1e-12 anywhere: docs/recordings.md).
recordings: kernels
	$(PY) -m cdpr_fk.nodes.sim_recording --regenerate $(filter-out %_true_robot.yaml %_mismatched_robot.yaml recordings/numerics.yaml,$(sort $(wildcard recordings/*.yaml)))
	$(PY) tools/check_recordings.py --write-numerics

# Regenerate every recording into a scratch directory and check that promise (~20 s).
check-recordings: kernels
	$(PY) tools/check_recordings.py

# Calibrate the CRAFT-like robot on the simulated calibration recording (model error from a
# perturbed "true" robot) and report FK before/after on the held-out validation recording.
calibrate-demo: kernels
	$(VENV)/bin/cdpr_calibrate --robot cdpr_fk/cdpr_fk/robots/craft_like_4c.yaml \
	  --bag recordings/craft_like_4c_calibration.mcap \
	  --validation-bag recordings/craft_like_4c_validation.mcap \
	  --out reports/calibration_demo/craft_like_4c_calibrated.yaml \
	  --report-dir reports/calibration_demo
	$(VENV)/bin/cdpr_calibrate --robot cdpr_fk/cdpr_fk/robots/uacdpr_like_4c.yaml \
	  --bag recordings/uacdpr_like_4c_calibration.mcap \
	  --validation-bag recordings/uacdpr_like_4c_validation.mcap \
	  --no-tracker --load-cell-std 0.5 --imu-std 0.02 \
	  --out reports/calibration_demo/uacdpr_like_4c_self_calibrated.yaml \
	  --report-dir reports/calibration_demo/no_tracker
	$(VENV)/bin/cdpr_calibrate --robot cdpr_fk/cdpr_fk/robots/craft_like_4c.yaml \
	  --bag recordings/craft_like_4c_lab_calibration.mcap \
	  --validation-bag recordings/craft_like_4c_lab_validation.mcap \
	  --tracker-registration estimate --target-offset estimate --clock-offset estimate \
	  --tracker-std 5e-6 --tracker-std-per-m 2.5e-6 \
	  --out reports/calibration_demo/craft_like_4c_lab_calibrated.yaml \
	  --report-dir reports/calibration_demo/lab

bench-calibration: kernels
	$(PY) bench/calibration.py

clean-ws:
	rm -rf ros_ws/build ros_ws/install ros_ws/log

# ament_flake8 / ament_pep257: fix the mechanical findings, list the rest (tools/LINT.md)
.PHONY: lint
lint: venv
	$(PY) tools/lint_fix.py

# Issue 16's "before": fk_node's static FK on the UNIBO-like robot's recordings (nominal file).
.PHONY: uacdpr-before
uacdpr-before: kernels
	$(PY) bench/uacdpr_before.py
