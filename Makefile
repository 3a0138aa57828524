# Two entry points for a fresh machine: `make demo` and `make test`.
# Both create (or reuse) .venv and install what they need, system packages included.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
APT_PKGS := gcc-arm-none-eabi libnewlib-arm-none-eabi chromium qemu-system-arm clang libclang-rt-14-dev cppcheck frama-c-base why3 cvc4

.PHONY: demo test bench lint format sysdeps venv clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

# Debian packages the tests need: the Cortex-M cross compiler, QEMU's Arm boards for HIL, clang
# with its libFuzzer and sanitizer runtimes, cppcheck with its MISRA C:2012 addon, Frama-C (its
# EVA and WP plugins) with Why3 and CVC4 for the core's proof, and Chromium for the dashboard's
# browser tests (Playwright drives Debian's build; it never downloads one). Installed only if missing.
sysdeps:
	@if ! command -v arm-none-eabi-gcc >/dev/null 2>&1 || \
	    ! test -e /usr/lib/arm-none-eabi/include/stdint.h || \
	    ! test -x /usr/bin/chromium || \
	    ! command -v qemu-system-arm >/dev/null 2>&1 || \
	    ! command -v cppcheck >/dev/null 2>&1 || \
	    ! command -v frama-c >/dev/null 2>&1 || \
	    ! command -v why3 >/dev/null 2>&1 || \
	    ! command -v cvc4 >/dev/null 2>&1 || \
	    ! ls /usr/lib/llvm-*/lib/clang/*/lib/linux/libclang_rt.fuzzer-*.a >/dev/null 2>&1; then \
	    echo "installing $(APT_PKGS)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(APT_PKGS); \
	fi

demo: $(STAMP)
	$(BIN)/lqigdg design configs/default.toml
	$(BIN)/lqigdg generate configs/default.toml -o out/default
	@echo "generated C core: out/default/core (plan: out/default/plan.json)"
	$(BIN)/lqigdg sitl configs/default.toml --scenario all --out out/sitl

# On every core (pytest-xdist); a module whose fixtures are costly stays on one worker (loadgroup);
# the tests marked serial (the browser's real-time session) run alone afterwards. Each part's
# per-test times are kept in build/junit-*.xml.
test: $(STAMP) sysdeps
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/pytest -n auto --dist loadgroup -m "not serial" --durations=25 --junitxml=build/junit-parallel.xml
	$(BIN)/pytest -m serial --junitxml=build/junit-serial.xml

# Benchmarks (not part of CI): the SITL real-time factor, the core's cost, ingest against MAVProxy,
# the command line's start.
bench: $(STAMP) sysdeps
	$(BIN)/python benchmarks/bench_sitl.py
	$(BIN)/python benchmarks/bench_campaign.py
	$(BIN)/python benchmarks/bench_core.py
	$(BIN)/python benchmarks/bench_ingest.py
	$(BIN)/python benchmarks/bench_cli.py

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

clean:
	rm -rf $(VENV) build *.egg-info
