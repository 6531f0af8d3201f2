# Two commands do all the set-up on a fresh machine (each creates .venv when missing):
#   make demo   the main job: ToyVID -> base detector -> SSGA finetune -> leaderboard
#   make test   the test suite (CPU, minutes)
PYTHON_BIN := .venv/bin/python
PYTEST_ARGS ?=

.PHONY: env test test-all demo study study-full study-quick cost clean

env:
	@bash tools/setup_env.sh

test: env
	$(PYTHON_BIN) -m pytest tests -m "not slow" -q $(PYTEST_ARGS)

test-all: env
	$(PYTHON_BIN) -m pytest tests -q $(PYTEST_ARGS)

demo: env
	bash tools/run_toy_demo.sh

# The ToyVID study, written to work_dirs/toy_study/report.md: the headline (base vs +SSGA)
# and the two memories on 3 generated datasets, the peers and SSGA on the toy DINO on the
# first (63.8 and 74.5 min on 2 cores from scratch before the memory part, which adds three
# finetunes of ~8 min, two at a time); study-full adds the paper's
# ablations on the first dataset (59 min more, measured before the narrow stage's ~7 min
# finetune joined them) and DINO on the other two (~30 min
# more); study-quick: the headline on one dataset (19.6 min from scratch, 2 threads).
# The study's six benchmarks, each the median of 3 passes, take about 10 min of it.
study: env
	$(PYTHON_BIN) tools/toy_vid_study.py --parts headline memory peers detr

study-full: env
	$(PYTHON_BIN) tools/toy_vid_study.py

study-quick: env
	$(PYTHON_BIN) tools/toy_vid_study.py --data-seeds 0 --parts headline

# What SSGA costs at full size (the R-50 Faster R-CNN and Deformable DETR configs at
# 600x1000, random weights), written to docs/cost.md; each config's timing is kept in
# work_dirs/cost (delete its json to re-time it). About 8 min on 2 cores.
cost: env
	$(PYTHON_BIN) tools/analysis_tools/cost_report.py --study work_dirs/toy_study

clean:
	rm -rf work_dirs data/toy_vid .pytest_cache
