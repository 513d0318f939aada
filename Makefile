# Every target bootstraps .venv itself, so a fresh clone needs only Python 3.11+ and make.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: serve test bench bench-stream bench-haptics bench-soak clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "Ribcage needs Python >= 3.11; set PYTHON=python3.11")'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

serve: $(STAMP)
	$(BIN)/ribcage serve $(ARGS)

test: $(STAMP)
	$(BIN)/python -m pytest $(PYTEST_ARGS)

bench: $(STAMP)
	$(BIN)/ribcage bench all

# The viewer's stream benchmark alone, e.g. make bench-stream ARGS="--clients 30 --seconds 10".
bench-stream: $(STAMP)
	$(BIN)/ribcage bench stream $(ARGS)

# The haptic force loop alone (thread and process variants), e.g. make bench-haptics ARGS="--seconds 20".
bench-haptics: $(STAMP)
	$(BIN)/ribcage bench haptics $(ARGS)

# A lecture held under load (30 clients, the stylus), e.g. make bench-soak ARGS="--minutes 1 --json soak.json".
bench-soak: $(STAMP)
	$(BIN)/ribcage bench soak $(ARGS)

clean:
	rm -rf $(VENV) build *.egg-info
