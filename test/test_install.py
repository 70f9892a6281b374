"""
The install on a real ROS 2 Jazzy system: package.xml, requirements-ros.txt and the launch file.

No Ubuntu 24.04 machine and no apt ROS are here, so these are static checks:

- every dependency in both package.xml files is a rosdep key verified against rosdistro
  (``test/data/rosdep_keys.txt`` names the rosdistro commit and how each key was resolved), and
  none is one of the names that are known not to be keys;
- every third-party module the package imports (``ms_speed_planner/``, ``launch/``) is covered by an
  ``exec_depend`` or by requirements-ros.txt, and every one the tests import by a ``test_depend``
  or by requirements-ros.txt;
- requirements-ros.txt has no ``ros-jazzy-*`` wheel and nothing that would put numpy 2 over apt's
  numpy 1.26;
- the launch file compiles, and, run against a stand-in of ``launch``/``launch_ros`` (neither is on
  PyPI), declares its arguments, starts the lifecycle node with the parameter file and ``autostart``,
  and rviz2 with the package's RViz config only under ``rviz:=true``.
"""

from __future__ import annotations

import ast
import importlib.util
import py_compile
import sys
import types
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from packaging.requirements import Requirement

from ms_speed_planner import interface

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parent.parent
KEYS_FILE = ROOT / "test" / "data" / "rosdep_keys.txt"
PACKAGE_XMLS = (ROOT / "package.xml", ROOT / "ms_speed_msgs_py" / "package.xml")
REQUIREMENTS = ROOT / "requirements-ros.txt"
LAUNCH_FILE = ROOT / "launch" / "speed_planner.launch.py"
DEPEND_TAGS = ("depend", "build_depend", "build_export_depend", "buildtool_depend", "buildtool_export_depend",
               "exec_depend", "test_depend", "doc_depend")
RUN_TAGS = ("depend", "exec_depend")
TEST_TAGS = ("depend", "exec_depend", "test_depend")
# Python module (top level) -> the rosdep keys and the pip distributions that provide it.  ROS
# packages are their own module; a module missing from here and from ROS_MODULES fails the test.
PYTHON_MODULES = {
    "numpy": ({"python3-numpy"}, {"numpy"}),
    "scipy": ({"python3-scipy"}, {"scipy"}),
    "yaml": ({"python3-yaml"}, set()),
    "matplotlib": ({"python3-matplotlib"}, set()),
    "tqdm": ({"python3-tqdm"}, set()),
    "casadi": ({"casadi-pip"}, {"casadi"}),
    "rosbags": ({"python3-rosbags-pip"}, {"rosbags"}),
    "mcap": ({"mcap-ros2-support"}, {"mcap"}),
    "mcap_ros2": ({"mcap-ros2-support"}, {"mcap-ros2-support"}),
    "dask": (set(), {"dask"}),
    "threadpoolctl": (set(), {"threadpoolctl"}),
    "distributed": (set(), {"distributed"}),
    "pytest": ({"python3-pytest"}, set()),
    "packaging": ({"python3-packaging"}, set()),
}
ROS_MODULES = {"rclpy", "std_msgs", "std_srvs", "geometry_msgs", "nav_msgs", "diagnostic_msgs", "visualization_msgs",
               "rosgraph_msgs", "lifecycle_msgs", "builtin_interfaces", "rcl_interfaces", "ament_index_python",
               "launch", "launch_ros", "ms_speed_msgs_py"}


def _verified_keys() -> tuple[dict[str, str], set[str], set[str]]:
    """Return ({key: resolution}, names that are not keys, keys deliberately not declared)."""
    keys, not_keys, optional = {}, set(), set()
    for line in KEYS_FILE.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        if line.startswith("!"):
            not_keys.add(line[1:].split()[0])
            continue
        parts = line.split(None, 2)
        assert len(parts) == 3, f"{KEYS_FILE.name}: malformed line {line!r}"
        if parts[0].startswith("~"):
            optional.add(parts[0][1:])
        else:
            keys[parts[0]] = parts[2]
    return keys, not_keys, optional


def _depends(path: Path, tags=DEPEND_TAGS) -> dict[str, str]:
    """Return {key: tag} of the dependency elements of a package.xml (format 3, no conditions used)."""
    root = ET.parse(path).getroot()
    assert root.tag == "package" and root.get("format") == "3", f"{path}: not a format-3 package.xml"
    out = {}
    for tag in tags:
        for el in root.findall(tag):
            out[el.text.strip()] = tag
    return out


def _requirements() -> list[Requirement]:
    reqs = []
    for line in REQUIREMENTS.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            reqs.append(Requirement(line))
    return reqs


def _third_party_imports(paths) -> dict[str, set[str]]:
    """Return {top-level module: files} of the absolute imports in ``paths`` that are not stdlib or local."""
    local = {"ms_speed_planner", "conftest", "rosutil"}
    found: dict[str, set[str]] = {}
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top not in local:
                    found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return found


def test_every_dependency_is_a_verified_rosdep_key():
    keys, not_keys, optional = _verified_keys()
    assert {"python3-casadi-pip", "python3-mcap-pip"} <= not_keys
    assert not (set(keys) & not_keys), "a name is listed both as a key and as not a key"
    for path in PACKAGE_XMLS:
        for key, tag in _depends(path).items():
            assert key not in not_keys, f"{path.name}: <{tag}>{key}</{tag}> is not a rosdep key (rosdistro)"
            assert key in keys, (f"{path.relative_to(ROOT)}: <{tag}>{key}</{tag}> was not checked against rosdistro: "
                                 f"resolve it and add it to {KEYS_FILE.relative_to(ROOT)}")
            assert key not in optional


def test_every_verified_key_is_used():
    """The list holds what the two package.xml files use (plus the names marked optional or not keys)."""
    keys, _, _ = _verified_keys()
    used = set()
    for path in PACKAGE_XMLS:
        used |= set(_depends(path))
    assert set(keys) - used == set()


def test_message_package_dependencies():
    deps = _depends(PACKAGE_XMLS[1])
    assert deps == {"ament_cmake": "buildtool_depend", "rosidl_default_generators": "buildtool_depend",
                    "std_msgs": "depend", "rosidl_default_runtime": "exec_depend"}
    root = ET.parse(PACKAGE_XMLS[1]).getroot()
    assert root.findtext("member_of_group") == "rosidl_interface_packages"


def test_run_time_imports_are_declared():
    run_keys = set(_depends(PACKAGE_XMLS[0], RUN_TAGS))
    pip = {r.name.lower() for r in _requirements()}
    files = sorted((ROOT / "ms_speed_planner").rglob("*.py")) + sorted((ROOT / "launch").glob("*.py"))
    imports = _third_party_imports(files)
    assert {"rclpy", "casadi", "numpy", "launch_ros"} <= set(imports)
    for module, where in sorted(imports.items()):
        if module in ROS_MODULES:
            assert module in run_keys, f"{module} (imported by {sorted(where)}) is not an exec_depend of package.xml"
            continue
        assert module in PYTHON_MODULES, f"unknown module {module} imported by {sorted(where)}: add it to package.xml " \
                                         "or requirements-ros.txt, and to PYTHON_MODULES here"
        keys, dists = PYTHON_MODULES[module]
        assert (keys & run_keys) or (dists & pip), (f"{module} (imported by {sorted(where)}) is neither an "
                                                   f"exec_depend ({sorted(keys)}) nor in requirements-ros.txt")


def test_test_imports_are_declared():
    test_keys = set(_depends(PACKAGE_XMLS[0], TEST_TAGS))
    pip = {r.name.lower() for r in _requirements()}
    imports = _third_party_imports(sorted((ROOT / "test").glob("*.py")))
    for module, where in sorted(imports.items()):
        if module in ROS_MODULES:
            assert module in test_keys, f"{module} (imported by {sorted(where)}) is not declared in package.xml"
            continue
        assert module in PYTHON_MODULES, f"unknown module {module} imported by {sorted(where)}"
        keys, dists = PYTHON_MODULES[module]
        assert (keys & test_keys) or (dists & pip), f"{module} (imported by {sorted(where)}) is not declared"


def test_requirements_ros_is_pip_only_and_keeps_numpy_1():
    reqs = _requirements()
    names = {r.name.lower() for r in reqs}
    assert {"casadi", "rosbags", "mcap", "mcap-ros2-support", "dask", "distributed"} <= names
    for req in reqs:
        assert not req.name.lower().startswith(("ros-jazzy-", "ros-")), f"{req}: ROS comes from apt, not from wheels"
        assert req.name.lower() not in ("rclpy", "launch", "launch-ros"), f"{req}: from apt"
    for req in reqs:
        if req.name.lower() == "numpy":
            assert req.specifier.contains("1.26.4"), f"{req} rejects Ubuntu 24.04's numpy 1.26.4"
            assert not req.specifier.contains("2.0.0") and not req.specifier.contains("2.4.6"), \
                f"{req} would let numpy 2 replace apt's numpy 1"
    # apt provides these: a pip copy would shadow apt's build for numpy 1 (scipy is the exception:
    # apt's 1.11 lacks the 2-D make_smoothing_spline of core/road/smoothing.py; see requirements-ros.txt)
    assert not names & {"matplotlib", "pyyaml", "tqdm"}


def test_launch_file_compiles():
    py_compile.compile(str(LAUNCH_FILE), doraise=True, cfile=None)


class _Recorder:
    """Stand-in for a launch class: records its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stub_launch_modules(share: Path) -> dict[str, types.ModuleType]:
    """Modules named like launch, launch_ros and ament_index_python whose classes only record arguments."""
    def module(name, **attrs):
        m = types.ModuleType(name)
        m.__dict__.update(attrs)
        return m

    classes = {n: type(n, (_Recorder,), {}) for n in ("LaunchDescription", "DeclareLaunchArgument", "IfCondition",
                                                      "LaunchConfiguration", "Node", "ParameterValue")}
    return {
        "ament_index_python": module("ament_index_python"),
        "ament_index_python.packages": module("ament_index_python.packages",
                                              get_package_share_directory=lambda name: str(share)),
        "launch": module("launch", LaunchDescription=classes["LaunchDescription"]),
        "launch.actions": module("launch.actions", DeclareLaunchArgument=classes["DeclareLaunchArgument"]),
        "launch.conditions": module("launch.conditions", IfCondition=classes["IfCondition"]),
        "launch.substitutions": module("launch.substitutions", LaunchConfiguration=classes["LaunchConfiguration"]),
        "launch_ros": module("launch_ros"),
        "launch_ros.actions": module("launch_ros.actions", Node=classes["Node"]),
        "launch_ros.parameter_descriptions": module("launch_ros.parameter_descriptions",
                                                    ParameterValue=classes["ParameterValue"]),
    }


def test_launch_description(monkeypatch, tmp_path):
    share = tmp_path / "share" / "ms_speed_planner"
    for name, module in _stub_launch_modules(share).items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("speed_planner_launch", LAUNCH_FILE)
    launch_file = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch_file)
    description = launch_file.generate_launch_description()
    entities = description.args[0]
    declared = {e.args[0]: e.kwargs["default_value"] for e in entities if type(e).__name__ == "DeclareLaunchArgument"}
    assert declared["autostart"] == "true" and declared["rviz"] == "false" and declared["plot"] == "false"
    assert declared["params_file"] == str(share / "config" / "ms_speed_planner.yaml")
    assert declared["rviz_config"] == str(share / "config" / "speed_planner.rviz")
    nodes = {e.kwargs["package"]: e.kwargs for e in entities if type(e).__name__ == "Node"}
    assert set(nodes) == {"ms_speed_planner", "rviz2", "rqt_plot"}

    planner = nodes["ms_speed_planner"]
    assert planner["executable"] == interface.NODE_EXECUTABLE and planner["name"] == interface.NODE_NAME
    assert "condition" not in planner
    params_file, overrides = planner["parameters"]
    assert params_file.args == ("params_file",)
    assert {k: v.args[0].args[0] for k, v in overrides.items()} == {"use_sim_time": "use_sim_time",
                                                                    "autostart": "autostart"}
    assert all(v.kwargs == {"value_type": bool} for v in overrides.values())
    assert {(src, dst.args[0]) for src, dst in planner["remappings"]} == {
        (interface.PATH_INPUT.name, "path_topic"), (interface.ODOM_INPUT.name, "odom_topic")}

    rviz = nodes["rviz2"]
    assert rviz["executable"] == "rviz2"
    assert rviz["arguments"][0] == "-d" and rviz["arguments"][1].args == ("rviz_config",)
    assert rviz["condition"].args[0].args == ("rviz",)
    plot = nodes["rqt_plot"]
    assert plot["condition"].args[0].args == ("plot",)
    assert list(plot["arguments"]) == [f"{interface.TARGET_SPEED.resolved}/data", f"{interface.MSI.resolved}/data"]


def test_setup_installs_the_viewer_configs():
    """setup.py's data_files carry the RViz config and the Foxglove layout into share/<pkg>/config."""
    text = (ROOT / "setup.py").read_text()
    assert '"config/*.rviz"' in text and '"config/*.json"' in text
    assert (ROOT / "config" / "speed_planner.rviz").is_file()
    assert (ROOT / "config" / "speed_planner.foxglove.json").is_file()
