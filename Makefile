# `make demo` and `make test` work on a fresh machine: they build .venv with the pinned versions first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEMO   ?= demo_out

.PHONY: demo test test-fast lint install browser clean

install: $(STAMP)

$(STAMP): pyproject.toml requirements.lock
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "hqov3d needs Python 3.11 or later; " \
	  "this is " + sys.version.split()[0] + ": make PYTHON=python3.11 ...")'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --disable-pip-version-check -c requirements.lock -e '.[dev,ray]'
	touch $(STAMP)

test: lint browser
	$(BIN)/python -m pytest -q

browser:  # Debian's Chromium for the review page's browser test, when missing and we may install it (root + apt)
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium; } \
	  >/tmp/hqov3d-chromium-install.log 2>&1; } || \
	  echo "no chromium (see /tmp/hqov3d-chromium-install.log): the browser test will skip and say so"

test-fast: $(STAMP)  # the edit loop: no slow integration tests, no lint
	$(BIN)/python -m pytest -q -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check hqov3d tests bench

demo: $(STAMP)
	$(BIN)/hqov3d synth --out $(DEMO)/synth --scenes 24 --samples-per-scene 5 --seed 0 --workers 2
	$(BIN)/hqov3d info $(DEMO)/synth
	$(BIN)/hqov3d show $(DEMO)/synth --frame 0 --out $(DEMO)/pictures
	$(BIN)/hqov3d train-denoiser $(DEMO)/synth --split synth_train --out $(DEMO)/denoiser --config configs/denoiser_cpu.toml
	$(BIN)/hqov3d propose $(DEMO)/synth --split synth_val --seeker gt2d --method baseline --out $(DEMO)/baseline
	$(BIN)/hqov3d propose $(DEMO)/synth --split synth_val --seeker gt2d --method imcv --out $(DEMO)/imcv
	$(BIN)/hqov3d refine $(DEMO)/imcv --data $(DEMO)/synth --split synth_val --checkpoint $(DEMO)/denoiser --out $(DEMO)/imcv+aca
	$(BIN)/hqov3d track $(DEMO)/imcv --data $(DEMO)/synth --split synth_val --out $(DEMO)/imcv+track
	for run in baseline imcv imcv+aca imcv+track; do \
	  $(BIN)/hqov3d evaluate $(DEMO)/$$run --data $(DEMO)/synth --split synth_val --out $(DEMO)/eval/$$run || exit 1; done
	$(BIN)/hqov3d show $(DEMO)/synth --split synth_val --frame 0 --predictions $(DEMO)/imcv+aca --out $(DEMO)/pictures/imcv+aca
	$(BIN)/hqov3d export $(DEMO)/imcv+aca --data $(DEMO)/synth --split synth_val --to mmdet3d \
	  --out $(DEMO)/export/nuscenes_infos_pseudo.pkl --overwrite
	$(BIN)/hqov3d review $(DEMO)/imcv+track --data $(DEMO)/synth --split synth_val --out $(DEMO)/review
	@echo "Novel classes on the held-out synthetic scenes (same GT2D boxes for every row):"
	@$(BIN)/hqov3d compare "Find n' (baseline)=$(DEMO)/eval/baseline" "HQ-OV3D* (IMCV)=$(DEMO)/eval/imcv" \
	  "HQ-OV3D (IMCV + ACA)=$(DEMO)/eval/imcv+aca" "IMCV + tracks (beyond the paper)=$(DEMO)/eval/imcv+track"
	@echo "demo done: results in $(DEMO)/{baseline,imcv,imcv+aca,imcv+track} (nuScenes results JSON + provenance),"
	@echo "           reports in $(DEMO)/eval/*/report.md, pictures in $(DEMO)/pictures and $(DEMO)/eval/*/*.png,"
	@echo "           mmdetection3d training infos (base GT + pseudo-labels) in $(DEMO)/export,"
	@echo "           the review page (open in a browser, no server needed) at $(DEMO)/review/index.html"

clean:
	rm -rf $(VENV) $(DEMO) .pytest_cache .hypothesis
