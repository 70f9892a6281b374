"""
Planner configuration: every parameter declared once, with its range and description.

The same table serves the ROS node (which declares each field as a ROS
parameter with a descriptor) and the offline tools (which read the same
YAML file, ``config/ms_speed_planner.yaml``).  Structural parameters are
read-only in the node; the others can be changed while it runs.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any, Mapping

from ms_speed_planner.errors import ConfigError

G_MPS2 = 9.80665
"""Standard gravity [m/s^2]."""

COST_NAMES = ("min_time", "jerk", "acceleration", "ms", "adaptive")
"""Cost functions of the paper (Tables 1-3), selectable by name."""

ADAPTIVE_MSI_CHOICES = ("node", "start")
"""``adaptive_msi``: the predicted MSI at each node (the paper's reading), or the MSI at the horizon's start, frozen."""
H_INTEGRAL_CHOICES = ("distance", "time")
"""``h_integral``: h integrated over arc length (the paper's space-domain reading), or over time (h/v per metre)."""
ADAPTIVE_NORMALISATION_CHOICES = ("none", "susceptibility")
"""``adaptive_normalisation``: MSI/100 (the paper's reading), or MSI/(100 P), the share of its saturation."""

SOLVER_NAMES = ("sqp", "ipopt")
ISO_FILTER_NAMES = ("exact", "zuo_nayfeh_5")


def _p(default: Any, description: str, *, lo: float | None = None, hi: float | None = None,
       read_only: bool = False, choices: tuple[str, ...] | None = None, free_text: bool = False) -> Any:
    """Declare one parameter: default, description, closed range or choices (or free text), read-only flag."""
    return dataclasses.field(default=default, metadata={
        "description": description, "lo": lo, "hi": hi, "read_only": read_only, "choices": choices,
        "free_text": free_text})


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlannerConfig:
    """
    All parameters of the planner, node and offline tools (SI units, unit in each name).

    Build with :func:`load_config` or ``PlannerConfig(**overrides)``; every
    value is range-checked and cross-checked on construction, raising
    :class:`~ms_speed_planner.errors.ConfigError` with the reason.
    """

    # --- cost (paper Tables 1-3; scale documented in docs/science.md §5) ---
    cost: str = _p("adaptive", "Cost function: min_time, jerk, acceleration, ms or adaptive.",
                   choices=COST_NAMES)
    c_t: float = _p(1.0, "Weight of travel time, C_t [1]: the stage cost C_t/v is seconds per metre.",
                    lo=0.0, hi=1.0e3)
    c_u: float = _p(0.01, "Regularising jerk weight C_u [s^6/m^3]: stage cost C_u*j^2 per metre.",
                    lo=0.0, hi=1.0e3)
    c_j: float = _p(50.0, "Jerk weight C_j of the jerk cost [s^6/m^3] (replaces C_u there, C_j >> C_u).",
                    lo=0.0, hi=1.0e5)
    c_a: float = _p(0.03, "Acceleration weight C_a [s^4/m^3]: stage cost C_a*(a_t^2+a_n^2) per metre.",
                    lo=0.0, hi=1.0e4)
    c_ms: float = _p(30.0, "Motion-sickness weight C_MS [1/m]: stage cost C_MS*h (ms) or "
                     "C_MS*h*MSI/100 (adaptive) per metre of road; the default suits adaptive "
                     "(about +20 % travel time on the A1), ms wants about 0.1.", lo=0.0, hi=1.0e4)
    adaptive_msi: str = _p("node", "The MSI that weights h in the adaptive cost: node (the paper's reading: the "
                           "predicted MSI at each node of the horizon) or start (the passengers' MSI at the start "
                           "of the horizon, frozen over it); docs/science.md §5.", choices=ADAPTIVE_MSI_CHOICES)
    h_integral: str = _p("distance", "How the ms and adaptive costs integrate h: distance (the paper's "
                         "space-domain reading, C_MS per metre) or time (the integral of h dt = h/v ds, C_MS per "
                         "second); docs/science.md §5.", choices=H_INTEGRAL_CHOICES)
    adaptive_normalisation: str = _p("none", "MSI scale of the adaptive cost: none (the paper's reading, "
                                     "h*MSI/100) or susceptibility (h*MSI/(100*P), the MSI as a share of its "
                                     "saturation, so that C_MS means the same for every passenger group).",
                                     choices=ADAPTIVE_NORMALISATION_CHOICES)
    # --- vehicle limits (paper section 2) ---
    v_max_mps: float = _p(36.11, "Global speed limit [m/s] where the road gives none (130 km/h).",
                          lo=0.5, hi=100.0)
    v_min_mps: float = _p(1.0, "Lowest speed of the space-domain model [m/s]; must be > 0 "
                          "(d/ds = (1/v) d/dt). Below it the final stop is planned in time.",
                          lo=0.05, hi=20.0)
    a_max_mps2: float = _p(0.3 * G_MPS2, "Bound on the total acceleration sqrt(a_t^2+a_n^2) [m/s^2] "
                           "(0.3 g, touring driving).", lo=0.1, hi=15.0)
    j_max_mps3: float = _p(3.0, "Bound on the tangential jerk |j| [m/s^3].", lo=0.1, hi=50.0)
    # --- passenger (UniPG, docs/science.md §3) ---
    susceptibility: float = _p(0.85, "Susceptibility P of the passengers [1]: MSI saturates at 100*P %.",
                               lo=0.01, hi=1.0)
    msi_target_pct: float = _p(0.0, "Comfort budget [%]: when > 0, each new path is pre-planned off the tick "
                               "for the fastest profile whose peak MSI stays at or below this, which the planner "
                               "then follows (docs/comparison.md, the comfort budget); 0: off.", lo=0.0, hi=100.0)
    ms_time_constant_s: float = _p(900.0, "Time constant mu of the MSI leaky integrator [s].",
                                   lo=60.0, hi=7200.0, read_only=True)
    ms_gain: float = _p(1.414, "Gain k of the horizontal UniPG band-pass [1].", lo=0.01, hi=100.0,
                        read_only=True)
    iso_filter: str = _p("exact", "ISO 2631-1 Wf realisation for the MSDV cross-check: exact or "
                         "zuo_nayfeh_5.", choices=ISO_FILTER_NAMES, read_only=True)
    # --- optimiser (docs/science.md §2 and §6) ---
    horizon_steps: int = _p(40, "Number of NMPC steps; preview time is about horizon_steps*step_time_s.",
                            lo=5, hi=400, read_only=True)
    step_time_s: float = _p(0.5, "Step of each optimisation in time units: ds = v0*step_time_s [s].",
                            lo=0.05, hi=5.0, read_only=True)
    solver: str = _p("sqp", "NLP solver: sqp (SQP with HPIPM; a solve cut short uses its iterate when the steps "
                     "driven first keep every limit, IPOPT otherwise) or ipopt (IPOPT alone, the reference); "
                     "see docs/performance.md.", choices=SOLVER_NAMES, read_only=True)
    max_iter: int = _p(200, "Iteration limit of one solve [1].", lo=0, hi=10000)
    solve_timeout_s: float = _p(0.08, "Wall-time limit of one solve [s]; past it the fallback is used; "
                                "0: no wall-time limit, iterations only.", lo=0.0, hi=60.0)
    # --- road ---
    road_smoothing_m: float = _p(2.0, "Largest distance the smoothing may move the road off its waypoints [m].",
                                 lo=0.0, hi=100.0, read_only=True)
    road_max_gap_m: float = _p(10000.0, "Largest distance between consecutive waypoints [m]; "
                               "a larger jump is an error.", lo=1.0, hi=1.0e6, read_only=True)
    # --- node ---
    rate_hz: float = _p(10.0, "Tick rate of the node [Hz].", lo=0.1, hi=100.0, read_only=True)
    odom_timeout_s: float = _p(0.5, "Odometry older than this is stale [s]: warning and safe "
                               "deceleration.", lo=0.01, hi=60.0)
    max_lateral_offset_m: float = _p(5.0, "Vehicle farther than this from the path is off the path [m].",
                                     lo=0.1, hi=1000.0)
    safe_decel_mps2: float = _p(1.5, "Deceleration of the jerk-limited safe stop used on stale or implausible "
                                "odometry [m/s^2].", lo=0.1, hi=10.0)
    # --- safety envelope (docs/reliability.md) ---
    max_clock_skew_s: float = _p(0.2, "Odometry stamped more than this after the node clock is rejected as "
                                 "coming from the future [s].", lo=0.0, hi=10.0)
    max_odom_gap_s: float = _p(1.0, "Longest interval between odometry messages that the passenger estimator "
                               "integrates and the plausibility checks bridge; a longer one is a gap [s].",
                               lo=0.05, hi=60.0)
    speed_noise_mps: float = _p(0.5, "Tolerance of the speed-jump check: |dv| may exceed a_max*dt by this "
                                "much [m/s].", lo=0.0, hi=20.0)
    speed_margin_mps: float = _p(5.0, "A measured speed above v_max_mps plus this is implausible [m/s].",
                                 lo=0.0, hi=100.0)
    position_noise_m: float = _p(1.0, "Tolerance of the position-jump check: the position may move this much "
                                 "farther than the speed allows [m].", lo=0.0, hi=100.0)
    max_heading_error_deg: float = _p(90.0, "Odometry heading farther than this from the path's is a "
                                      "localisation fault (180: no check) [deg].", lo=5.0, hi=180.0)
    recovery_samples: int = _p(5, "Consecutive plausible odometry messages needed to leave a fault [1].",
                               lo=1, hi=1000)
    replan_speed_deviation_mps: float = _p(2.0, "The NMPC starts from the last plan's speed and acceleration "
                                           "while the measured speed is this close to the plan's (else from "
                                           "the measurement) [m/s].", lo=0.0, hi=20.0)
    state_file: str = _p("", "File where the node keeps the passengers' motion-sickness state, so that a "
                         "restart mid-trip resumes it (empty: not kept) [path].", read_only=True, free_text=True)
    # --- ROS interface of the node (docs/node.md) ---
    autostart: bool = _p(True, "Configure and activate the lifecycle node at start-up, so that ros2 run just "
                         "works (false: wait for a lifecycle manager) [1].", read_only=True, choices=(True, False))
    path_durability: str = _p("both", "QoS durability of the path subscription: both (a latched and a volatile "
                              "subscription, so that either kind of publisher is heard), transient_local or "
                              "volatile.", read_only=True, choices=("both", "transient_local", "volatile"))
    odom_reliability: str = _p("best_effort", "QoS reliability of the odometry subscription: best_effort "
                               "(hears reliable and sensor-data publishers) or reliable.", read_only=True,
                               choices=("best_effort", "reliable"))
    odom_queue_depth: int = _p(1, "Depth of the odometry subscription's queue: 1 keeps only the latest message, "
                               "so that a slow tick never leaves a backlog; the replay sets a deeper one, "
                               "because it sends odometry ahead of the next tick without waiting [1].",
                               lo=1, hi=1000, read_only=True)
    diagnostics_period_s: float = _p(1.0, "Period of the aggregated /diagnostics status [s].", lo=0.1, hi=60.0,
                                     read_only=True)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if _kind(f) == "float" and isinstance(value, int) and not isinstance(value, bool):
                object.__setattr__(self, f.name, float(value))  # YAML "2" for a float field
            _check_field(f, getattr(self, f.name))
        problems = cross_check(self)
        if problems:
            raise ConfigError("; ".join(problems))

    def replace(self, **changes: Any) -> "PlannerConfig":
        """Return a copy with ``changes`` applied (checked like the constructor; an unknown name is a ConfigError)."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ConfigError(f"unknown parameter(s) {', '.join(unknown)}")
        return dataclasses.replace(self, **changes)


def cross_check(cfg: PlannerConfig) -> list[str]:
    """Return the reasons, if any, why these values cannot be used together."""
    problems = []
    if cfg.v_min_mps >= cfg.v_max_mps:
        problems.append(f"v_min_mps ({cfg.v_min_mps}) must be below v_max_mps ({cfg.v_max_mps})")
    if cfg.cost != "min_time" and cfg.cost != "jerk" and cfg.c_t == 0.0 and cfg.c_u == 0.0:
        problems.append("c_t and c_u are both 0: the problem has no well-posed cost")
    if cfg.msi_target_pct > 0.0 and cfg.msi_target_pct >= 100.0 * cfg.susceptibility:
        problems.append(f"msi_target_pct ({cfg.msi_target_pct:g}) must be below the MSI's saturation 100 * "
                        f"susceptibility ({100.0 * cfg.susceptibility:g} %)")
    return problems


def parameter_specs() -> list[dataclasses.Field]:
    """Return the parameter fields of :class:`PlannerConfig` in declaration order."""
    return list(dataclasses.fields(PlannerConfig))


def _kind(f: dataclasses.Field) -> str:
    """Return 'float', 'int' or 'str' for a parameter field."""
    return f.type if isinstance(f.type, str) else f.type.__name__


def _check_field(f: dataclasses.Field, value: Any) -> None:
    meta = f.metadata
    expected = {"float": float, "int": int, "str": str, "bool": bool}[_kind(f)]
    if (isinstance(value, bool) and expected is not bool) or not isinstance(value, expected):
        raise ConfigError(f"parameter {f.name!r} must be of type {expected.__name__}, got {value!r}")
    if meta["choices"] is not None and value not in meta["choices"]:
        raise ConfigError(f"parameter {f.name!r} is {value!r}; choose one of {', '.join(meta['choices'])}")
    if expected in (float, int) and not isinstance(value, bool):
        if not math.isfinite(value):
            raise ConfigError(f"parameter {f.name!r} must be finite, got {value!r}")
        if meta["lo"] is not None and value < meta["lo"]:
            raise ConfigError(f"parameter {f.name!r} = {value!r} is below its minimum {meta['lo']}")
        if meta["hi"] is not None and value > meta["hi"]:
            raise ConfigError(f"parameter {f.name!r} = {value!r} is above its maximum {meta['hi']}")


def default_config_path() -> Path:
    """
    Return the path of the package's YAML file.

    Looks in the ament share directory first (colcon or ``pip install .``),
    then next to the source tree (editable install).
    """
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("ms_speed_planner")) / "config")
    except Exception:  # noqa: BLE001 - ament index absent or package not registered
        pass
    prefix = os.environ.get("VIRTUAL_ENV")
    if prefix:
        candidates.append(Path(prefix) / "share" / "ms_speed_planner" / "config")
    candidates.append(Path(__file__).resolve().parent.parent / "config")
    for c in candidates:
        if (c / "ms_speed_planner.yaml").is_file():
            return c / "ms_speed_planner.yaml"
    raise ConfigError("cannot find config/ms_speed_planner.yaml in " + ", ".join(map(str, candidates)))


def read_parameter_file(path: str | os.PathLike) -> dict[str, Any]:
    """
    Read the ``ros__parameters`` of a ROS 2 parameter YAML file.

    The file may hold one node section (any name, ``/**`` included).
    """
    import yaml

    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such parameter file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a parameter file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}); a parameter file is YAML") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(doc, dict) or not doc:
        raise ConfigError(f"{path}: expected a mapping '<node>: {{ros__parameters: ...}}'")
    params: dict[str, Any] = {}
    for node, section in doc.items():
        if not isinstance(section, dict) or "ros__parameters" not in section:
            raise ConfigError(f"{path}: section {node!r} has no 'ros__parameters'")
        values = section["ros__parameters"] or {}
        if not isinstance(values, dict) or not all(isinstance(k, str) for k in values):
            raise ConfigError(f"{path}: the 'ros__parameters' of {node!r} must map parameter names to values")
        params.update(values)
    return params


def load_config(path: str | os.PathLike | None = None,
                overrides: Mapping[str, Any] | None = None) -> PlannerConfig:
    """
    Build a :class:`PlannerConfig` from a parameter file and overrides.

    Parameters
    ----------
    path : path-like, optional
        ROS 2 parameter YAML; default :func:`default_config_path`.
    overrides : mapping, optional
        Values that win over the file (for example from ``--param name:=value``).
    """
    values = read_parameter_file(path if path is not None else default_config_path())
    values.update(overrides or {})
    known = {f.name for f in parameter_specs()}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(f"unknown parameter(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    return PlannerConfig(**values)


def parse_override(text: str) -> tuple[str, Any]:
    """
    Parse ``name:=value`` (as ``ros2 run --ros-args -p``) into a typed pair.

    The value is converted to the parameter's declared type.
    """
    if ":=" not in text:
        raise ConfigError(f"parameter override {text!r} must look like name:=value")
    name, raw = text.split(":=", 1)
    fields = {f.name: f for f in parameter_specs()}
    if name not in fields:
        raise ConfigError(f"unknown parameter {name!r} in override {text!r}")
    kind = _kind(fields[name])
    try:
        value = {"float": float, "int": int, "str": str, "bool": _parse_bool}[kind](raw)
    except ValueError:
        raise ConfigError(f"parameter {name!r} needs a {kind}, got {raw!r}") from None
    return name, value


def _parse_bool(text: str) -> bool:
    lowered = text.strip().lower()
    if lowered in ("true", "1", "yes", "on"):
        return True
    if lowered in ("false", "0", "no", "off"):
        return False
    raise ValueError(text)


def parameter_table_markdown() -> str:
    """
    Return the parameter table of ``docs/node.md`` (name, type, default, range, read-only, description).

    The table is generated from the declarations above, so that the docs, the
    ROS descriptors and the YAML cannot disagree (``test/test_config.py`` checks it).
    """
    rows = ["| parameter | type | default | range or choices | read-only | description |",
            "|---|---|---|---|---|---|"]
    defaults = PlannerConfig()
    for f in parameter_specs():
        meta = f.metadata
        if meta["choices"]:
            span = ", ".join(str(c).lower() if isinstance(c, bool) else str(c) for c in meta["choices"])
        elif meta["lo"] is not None or meta["hi"] is not None:
            span = f"[{meta['lo']:g}, {meta['hi']:g}]"
        else:
            span = "free text"
        value = getattr(defaults, f.name)
        rows.append(f"| `{f.name}` | {_kind(f)} | {str(value).lower() if isinstance(value, bool) else value} | "
                    f"{span} | {'yes' if meta['read_only'] else ''} | {meta['description'].replace('|', chr(92) + '|')} |")
    return "\n".join(rows) + "\n"
