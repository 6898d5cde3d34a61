# scancov — the two commands of the README, and a few helpers.
#   make run    the service: scancov serve on out/scancov.db with the data root out/data
#               (simulates a demo sequence there first, once)
#   make demo   ICP on a scan pair the repository generates, with the known answer
#   make test   every check CI runs: formatting, clippy, all tests
#   make bench  criterion benchmarks (set SCANCOV_REAL_DATA for the real-data figures)
#   make bench-icp-peers  ICP on the real small_gicp pair beside small_gicp (benches/icp_peers.py)
#   make bench-odometry-peers  scancov odometry beside KISS-ICP on simulated sequences and
#               riverside02 0–165 (benches/odometry_peers.py; the real one needs SCANCOV_REAL_DATA)
#   make bench-labelling-peers  labelling beside Open3D and small_gicp (benches/labelling_peers.py)
#   make simulate  a 100-frame mixed-world sequence in out/sim-mixed, with a preview PNG
#   make loadtest  the covariance service under load (benches/loadtest.sh), figures in the README
#   make soak   5 minutes of mixed traffic with keys, reloads and jobs (benches/soak.sh)
#   make fuzz   each cargo-fuzz target for FUZZ_SECONDS (default 60; fuzz/run.sh)
#   make fixtures  regenerate tests/fixtures/models with training/'s generator
#   make default-models  the shipped models/localization/3, models/slam/3 and models/README.md, from
#               nothing (simulate, label, export, train, evaluate; < 2 h on 2 cores; see models/README.md)
#   make model-report  the loss ablation (mixture, gaussian, paper) of the default-models recipe in
#               models/ABLATION.md, and Table III (training/model_report.sh; reuses default-models' data)
#   make table3  Table III of the shipped slam model (held-out simulated and real sequences) in
#               models/TABLE3.md
#   make table3-wheel  the same filters with the vehicle's wheel speed, on the whole simulated
#               routes of seed 3 (mixed, tunnel, highway, urban), in models/TABLE3_WHEEL.md
#   make texture-scale  the labels' Hessian scale with and without the simulator's surface
#               texture (urban, highway; training/texture_scale.sh)

CARGO ?= cargo
DEMO  ?= out/demo
PYTHON ?= python3

# ONNX Runtime, from the onnxruntime==1.31.1 wheel on PyPI (the build never downloads it; the
# server finds it in .ort/, see src/model/runtime.rs).
ORT_VERSION := 1.31.1
ORT_LIB     := .ort/libonnxruntime.so.$(ORT_VERSION)
export ORT_DYLIB_PATH ?= $(CURDIR)/$(ORT_LIB)

.PHONY: run test lint bench bench-claims bench-workers bench-icp-peers bench-odometry-peers bench-labelling-peers demo simulate onnxruntime fixtures loadtest soak fuzz default-models model-report table3 table3-wheel texture-scale FORCE

onnxruntime: $(ORT_LIB)

$(ORT_LIB):
	rm -rf .ort/wheel && mkdir -p .ort/wheel
	$(PYTHON) -m pip download --quiet --no-deps --only-binary=:all: \
		--platform manylinux_2_28_x86_64 --python-version 3.11 --implementation cp \
		-d .ort/wheel onnxruntime==$(ORT_VERSION)
	$(PYTHON) -c "import glob, shutil, zipfile; \
		z = zipfile.ZipFile(glob.glob('.ort/wheel/onnxruntime-*.whl')[0]); \
		src = z.open('onnxruntime/capi/libonnxruntime.so.$(ORT_VERSION)'); \
		shutil.copyfileobj(src, open('$(ORT_LIB).partial', 'wb'))"
	mv $(ORT_LIB).partial $(ORT_LIB)
	rm -rf .ort/wheel

# The Python side (training/, the Python client in clients/python/ — its stubs generated from
# proto/ when it is installed — and the tests in tests/python/): a project-local virtual
# environment, reinstalled when any of them (or a .proto) changes.
VENV       := .venv
VENV_STAMP := $(VENV)/.installed
CLIENT_SRC := $(wildcard clients/python/pyproject.toml clients/python/setup.py clients/python/scancov/*.py) \
              $(wildcard proto/scancov/v1/*.proto)
$(VENV_STAMP): training/pyproject.toml tests/python/requirements.txt $(CLIENT_SRC)
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet -e 'training[test]' -r tests/python/requirements.txt
	$(VENV)/bin/pip install --quiet ./clients/python
	touch $@

# Resumable: each stage keeps its output in out/default-models/ (knobs: training/default_models.sh).
default-models: $(ORT_LIB) $(VENV_STAMP)
	$(CARGO) build --release --locked --quiet
	training/default_models.sh

# The loss ablation and Table III (resumable, out/default-models/ablation/ and out/table3/; see
# training/model_report.sh).
model-report: $(ORT_LIB) $(VENV_STAMP)
	$(CARGO) build --release --locked --quiet
	training/model_report.sh

# Table III for the shipped slam model (resumable, out/table3/; see training/table3.sh).
table3: $(ORT_LIB) $(VENV_STAMP)
	$(CARGO) build --release --locked --quiet
	training/table3.sh

# Table III with the wheel speed (out/table3-wheel/): odometry increments and the odometer in every
# filter row, each world's whole route at seed 3 (the frame counts are those routes' lengths).
# WORK, OUT and MODELS may be set in the environment (another model: a WORK and OUT of its own).
table3-wheel: $(ORT_LIB) $(VENV_STAMP)
	$(CARGO) build --release --locked --quiet
	WORK=$${WORK:-out/table3-wheel} MEASUREMENT=increment WHEEL=1 \
	WORLDS="mixed tunnel highway urban" \
	FRAMES_mixed=3643 FRAMES_tunnel=1377 FRAMES_highway=1502 FRAMES_urban=2709 \
	OUT=$${OUT:-models/TABLE3_WHEEL.md} training/table3.sh

texture-scale: $(ORT_LIB) $(VENV_STAMP)
	$(CARGO) build --release --locked --quiet
	training/texture_scale.sh

fixtures: $(VENV_STAMP)
	$(VENV)/bin/python -m scancov_train.fixtures fixtures

loadtest: $(ORT_LIB) $(VENV_STAMP)
	$(CARGO) build --release --locked --quiet
	benches/loadtest.sh

soak: $(ORT_LIB)
	$(CARGO) build --release --locked --quiet
	benches/soak.sh

# Fuzzing with cargo-fuzz (installed into .tools/ on first use). cargo-fuzz passes nightly -Z
# flags to rustc; the machines have one stable toolchain, so fuzz/run.sh sets RUSTC_BOOTSTRAP=1,
# which lets stable rustc accept them. The instrumented build takes minutes: not in `make test`,
# which replays the committed corpus and crash artifacts instead (tests/fuzz_corpus.rs).
CARGO_FUZZ := .tools/bin/cargo-fuzz
$(CARGO_FUZZ):
	$(CARGO) install cargo-fuzz --locked --root .tools

fuzz: $(CARGO_FUZZ)
	fuzz/run.sh

# One release build serves `make run` and `make test` alike (`cargo test --release`), so the
# second command reuses what the first compiled. The first build takes ~15-20 min on 2 cores;
# cargo shows its progress.
SCANCOV := target/release/scancov

$(SCANCOV): FORCE
	@echo "building scancov (release profile; a first build takes ~15-20 min on 2 cores)"
	$(CARGO) build --release --locked --bin scancov

FORCE:

run: $(ORT_LIB) $(SCANCOV) out/data/urban-demo/poses.txt
	$(SCANCOV) serve --db out/scancov.db --data-root out/data

# 60 frames (~40 s): long enough that mid-sequence frames have a complete localization window
# (10 scans before, 20 after).
out/data/urban-demo/poses.txt: | $(SCANCOV)
	rm -rf out/data/urban-demo
	@echo "simulating the demo sequence out/data/urban-demo (60 frames, ~40 s)"
	$(SCANCOV) simulate --world urban --frames 60 --seed 1 --out out/data/urban-demo

demo:
	$(CARGO) run --release --quiet --example demo_pair -- $(DEMO)
	$(CARGO) run --release --quiet -- icp \
		--source $(DEMO)/source.ply --target $(DEMO)/target.ply \
		--max-correspondence-distance 1.0 --json
	@echo "reference transform ($(DEMO)/T_target_source.txt):" && cat $(DEMO)/T_target_source.txt

lint:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --all-targets --locked -- -D warnings

# The dashboard's browser tests drive Debian's chromium (tests/python/test_dashboard.py);
# Playwright never downloads a browser of its own.
CHROMIUM ?= /usr/bin/chromium
SUDO := $(if $(filter 0,$(shell id -u)),,sudo)
$(CHROMIUM):
	$(SUDO) apt-get install -y --no-install-recommends chromium || \
		{ $(SUDO) apt-get update && $(SUDO) apt-get install -y --no-install-recommends chromium; }

test: lint $(ORT_LIB) $(VENV_STAMP) $(CHROMIUM)
	@[ -n "$$SCANCOV_REAL_DATA" ] || echo "note: SCANCOV_REAL_DATA is not set: the real-data tests pass without checking anything (see README)"
	SCANCOV_TEST_PG=$${SCANCOV_TEST_PG:-postgres://root@127.0.0.1:5432} \
		$(CARGO) test --release --all-targets --locked
	SCANCOV_CHROMIUM=$(CHROMIUM) $(VENV)/bin/python -m pytest training/tests tests/python -q

bench:
	SCANCOV_TEST_PG=$${SCANCOV_TEST_PG:-postgres://root@127.0.0.1:5432} $(CARGO) bench --locked

# Frames per minute with 1, 2, 3 worker processes on the local PostgreSQL, and a killed worker's
# recovery time (benches/workers.sh).
bench-workers:
	$(CARGO) build --release --locked --quiet
	benches/workers.sh

# Queue claims per second and claim latency, 1 and 8 claimers, SQLite and the local PostgreSQL.
bench-claims:
	SCANCOV_TEST_PG=$${SCANCOV_TEST_PG:-postgres://root@127.0.0.1:5432} \
		$(CARGO) bench --locked --bench claims

# ICP on the real small_gicp pair: scancov's presets beside small_gicp 1.0.1 (PyPI), interleaved
# (benches/icp_peers.py; needs SCANCOV_REAL_DATA).
bench-icp-peers: $(VENV_STAMP) $(SCANCOV)
	$(VENV)/bin/pip install --quiet small_gicp==1.0.1
	$(VENV)/bin/python benches/icp_peers.py

# scancov odometry beside KISS-ICP 1.3.0 (PyPI), interleaved, 1 and 2 threads: ms/frame, APE and
# RPE on simulated urban / highway / mixed (out/odometry-peers/) and riverside02 keyframes 0–165
# (benches/odometry_peers.py; skips riverside02 without SCANCOV_REAL_DATA).
bench-odometry-peers: $(VENV_STAMP) $(SCANCOV)
	$(VENV)/bin/pip install --quiet kiss-icp==1.3.0
	$(VENV)/bin/python benches/odometry_peers.py

# Labelling (Algorithm 1, frames 10, 15, 19 of a simulated urban drive, localization, n = 100)
# with scancov's default build beside Open3D 0.20 and small_gicp 1.0.1 (PyPI), LABEL_ROUNDS
# interleaved rounds (benches/labelling_peers.py; Open3D's wheel needs Debian's libusb).
LABEL_ROUNDS ?= 3
LIBUSB := /usr/lib/x86_64-linux-gnu/libusb-1.0.so.0
$(LIBUSB):
	$(SUDO) apt-get install -y --no-install-recommends libusb-1.0-0 || \
		{ $(SUDO) apt-get update && $(SUDO) apt-get install -y --no-install-recommends libusb-1.0-0; }
bench-labelling-peers: $(VENV_STAMP) $(SCANCOV) $(LIBUSB)
	$(VENV)/bin/pip install --quiet open3d==0.20.0 small_gicp==1.0.1
	$(CARGO) build --release --locked --example label_table
	rm -rf out/sim-urban40
	$(SCANCOV) simulate --world urban --frames 40 --seed 1 --out out/sim-urban40
	for round in $$(seq $(LABEL_ROUNDS)); do \
		echo "== round $$round"; \
		target/release/examples/label_table out/sim-urban40 localization 100 10 15 19 || exit 1; \
		$(VENV)/bin/python benches/labelling_peers.py out/sim-urban40 --frames 10 15 19 || exit 1; \
		$(VENV)/bin/python benches/labelling_peers.py out/sim-urban40 --frames 10 15 19 \
			--engine small_gicp || exit 1; \
	done

simulate:
	rm -rf out/sim-mixed
	$(CARGO) run --release --quiet -- simulate --world mixed --frames 100 --seed 1 \
		--moving-objects --out out/sim-mixed --preview out/sim-mixed.png
