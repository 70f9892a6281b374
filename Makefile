# Two commands do all set-up: `make demo` and `make test` (each creates .venv if missing).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
STAMP := $(VENV)/.installed-stamp
PIP := $(VENV)/bin/pip install --disable-pip-version-check -q

.PHONY: demo test bench msgs clean-venv

# 1. the venv with the pinned run-time (requirements.txt) and build-only (requirements-build.txt) wheels
REQS_STAMP := $(VENV)/.requirements-stamp
# 2. the message package ms_speed_msgs_py, built with colcon and installed into the venv itself
MSGS := ms_speed_msgs_py
MSGS_STAMP := $(VENV)/.$(MSGS)-stamp
MSGS_SOURCES := $(MSGS)/package.xml $(MSGS)/CMakeLists.txt $(MSGS)/msg $(wildcard $(MSGS)/msg/*.msg)
MSGS_WORK := $(VENV)/ros_build
# 3. BLASFEO's AVX2 build for HPIPM, from a pinned wheel (ms_speed_planner/tools/blasfeo_setup.py; without
#    it, or on a CPU without AVX2, HPIPM runs on CasADi's own BLASFEO)
BLASFEO_STAMP := $(VENV)/.blasfeo-stamp
# 4. this package, editable (the $(STAMP) every target depends on)

$(STAMP): $(REQS_STAMP) $(MSGS_STAMP) $(BLASFEO_STAMP) setup.py setup.cfg package.xml
	$(PIP) --no-deps -e .
	touch $(STAMP)

# The ros-jazzy-* wheels' *.cmake files name their build host's Python and numpy include directories
# (/opt/python/cp3XX-cp3XX/...): point them at this venv's, else CMake stops on "non-existent path".
# Idempotent: it runs after every install, since an install can bring new unpatched files.
$(REQS_STAMP): requirements.txt requirements-build.txt
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(PIP) -r requirements.txt -r requirements-build.txt
	PYINC=$$($(VENV)/bin/python -c "import sysconfig; print(sysconfig.get_paths()['include'])") && \
	NPINC=$$($(VENV)/bin/python -c "import numpy; print(numpy.get_include())") && \
	grep -rlE '/opt/python/cp3[0-9]+-cp3[0-9]+' $(VENV)/share --include='*.cmake' | xargs -r sed -i -E \
	  -e "s#/opt/python/cp3[0-9]+-cp3[0-9]+/include/python3\.[0-9]+#$$PYINC#g" \
	  -e "s#/opt/python/cp3[0-9]+-cp3[0-9]+/lib/python3\.[0-9]+/site-packages/numpy/_core/include#$$NPINC#g"
	touch $@

# The venv is the ROS prefix (the ros-jazzy-* wheels install their libraries into $(VENV)/lib and their
# share/ into $(VENV)/share), so the package is installed into it as into /opt/ros/jazzy: the Python
# module lands in site-packages and the typesupport libraries in $(VENV)/lib, which the wheels'
# start-up hook already puts on LD_LIBRARY_PATH.  Nothing to source.  A clean build each time (about
# 20 s), run only when a file of the package or a requirement changed; the files of the previous
# build are removed first (its install manifest), and colcon's workspace setup scripts are dropped.
$(MSGS_STAMP): $(REQS_STAMP) $(MSGS_SOURCES)
	@echo "building $(MSGS) with colcon (log: $(MSGS_WORK)/build.log)"
	@V=$(abspath $(VENV)) && W=$(abspath $(MSGS_WORK)) && start=$$(date +%s) && \
	if [ -f $$W/install_manifest.txt ]; then xargs -r -d '\n' rm -f < $$W/install_manifest.txt; fi && \
	rm -rf $$W && mkdir -p $$W && \
	( env AMENT_PREFIX_PATH=$$V VIRTUAL_ENV=$$V PATH=$$V/bin:$$PATH \
	  $$V/bin/colcon --log-base $$W/log build --base-paths $(MSGS) --build-base $$W/build \
	    --install-base $$V --merge-install --event-handlers console_direct+ \
	    --cmake-args -DBUILD_TESTING=OFF -DPython3_EXECUTABLE=$$V/bin/python > $$W/build.log 2>&1 \
	  || { tail -n 40 $$W/build.log; exit 1; } ) && \
	cp $$W/build/$(MSGS)/install_manifest.txt $$W/install_manifest.txt && \
	cd $$V && rm -f setup.* local_setup.* _local_setup_util_*.py && \
	echo "built $(MSGS) in $$(( $$(date +%s) - start )) s"
	touch $@

$(BLASFEO_STAMP): $(REQS_STAMP) ms_speed_planner/tools/blasfeo_setup.py
	$(VENV)/bin/python -m ms_speed_planner.tools.blasfeo_setup --force
	touch $@

msgs: $(MSGS_STAMP)

demo: $(STAMP)
	ROS_AUTOMATIC_DISCOVERY_RANGE=$${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST} MPLBACKEND=Agg \
	$(VENV)/bin/ms-speed-planner demo --out results/demo --force

test: $(STAMP)
	ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST MPLBACKEND=Agg \
	$(VENV)/bin/python -m pytest -q -p no:cacheprovider -n 2 --dist loadgroup test

bench: $(STAMP)
	$(VENV)/bin/python bench/bench_ocp.py

clean-venv:
	rm -rf $(VENV)
