# `make demo` and `make test` work on a fresh machine: they build .venv with the pinned versions first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEMO   ?= demo_out

.PHONY: demo test install clean

install: $(STAMP)

$(STAMP): pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --disable-pip-version-check -c requirements.lock -e '.[dev]'
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/hqov3d synth --out $(DEMO)/synth --scenes 4 --seed 0
	$(BIN)/hqov3d info $(DEMO)/synth
	$(BIN)/hqov3d show $(DEMO)/synth --frame 0 --out $(DEMO)/pictures
	$(BIN)/hqov3d propose $(DEMO)/synth --split synth_val --seeker gt2d --method baseline --out $(DEMO)/baseline
	$(BIN)/hqov3d propose $(DEMO)/synth --split synth_val --seeker gt2d --method imcv --out $(DEMO)/imcv
	@echo "demo: synthetic nuScenes-format dataset in $(DEMO)/synth, pictures in $(DEMO)/pictures,"
	@echo "      novel-class proposals (nuScenes results JSON + per-frame provenance) in $(DEMO)/baseline and $(DEMO)/imcv"

clean:
	rm -rf $(VENV) $(DEMO) .pytest_cache .hypothesis
