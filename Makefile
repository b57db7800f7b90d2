# Fresh machine: `make demo` sets up .venv and runs the generator on the embedded default; `make test` runs the tests.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: setup demo test bench clean

setup: $(STAMP)

# torch is pinned and installed first: a plain `torch` requirement with no torch present would pull a CUDA build.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[test,dask,tensorboard,view]' 'distributed==2026.11.0'
	touch $@

# the main job on the embedded default: built-in motions, embedded bodies, rig8 -> HDF5 + summary; a rendered frame;
# one sequence exported as a synthetic C3D capture and solved back into a BVH with the shipped model
demo: $(STAMP)
	mkdir -p demo-out
	$(BIN)/cmu-occlu generate --layout rig8 --out demo-out/demo.h5 --force
	$(BIN)/cmu-occlu render demo-out/demo.h5 --sequence walk --frame 60 --out demo-out/walk_frame60.png --force
	$(BIN)/cmu-occlu export demo-out/demo.h5 --format c3d --sequence walk --out demo-out/c3d --force
	$(BIN)/mocap-solve demo-out/c3d/walk.c3d demo-out/walk.bvh --filled demo-out/walk_filled.c3d --force

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python benchmarks/visibility.py

clean:
	rm -rf demo-out .pytest_cache
