# The two commands of the README: `make train` and `make test`. Both set up what they need.
CARGO ?= cargo

.PHONY: setup build train test lint bench

# Project-local virtual environment with torch==2.11.0 (only when missing) and cargo-nextest.
setup:
	@./scripts/setup-torch.sh

build: setup
	$(CARGO) build --release -p rally

# Trains on the default stage with the embedded local cluster (learner + actor + games).
train: build
	./target/release/rally train $(ARGS)

# The whole test suite. The end-to-end tests run the debug `rally` binary, so build every target
# first (all targets: the same feature set as the tests, so nothing is compiled twice). The Python
# package (python/) goes into .venv before the Rust tests, since one of them serves a Python game;
# its own tests (pytest) run last. RALLY_PYTHON_TESTS=0 skips both Python steps.
test: setup
	$(CARGO) build --workspace --all-targets
	./scripts/python-tests.sh install
	$(CARGO) nextest run --workspace --no-fail-fast
	./scripts/python-tests.sh

lint: setup
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
