"""
The BLASFEO under HPIPM: which library a process loads, and that both give the same plans to rounding.

Each case runs in its own interpreter: the choice is made once per process, before HPIPM is loaded.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ms_speed_planner.core import blasfeo

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parent.parent
CASADI_DIR = Path(__import__("casadi").__file__).parent

# one SQP solve of a Furka hairpin window: the library in use and the plan
SCRIPT = """
import json, numpy as np
from ms_speed_planner.config import PlannerConfig
from ms_speed_planner.core import blasfeo
from ms_speed_planner.core.cost import weights_from_config
from ms_speed_planner.core.ocp import IX_V, N_X, SpeedOptimizer
from ms_speed_planner.core.planner import HorizonPlanner, limits_from_config
from ms_speed_planner.io.road_files import load_road
road = load_road({route!r}).slice(1500.0, 3500.0)
cfg = PlannerConfig(horizon_steps=20, solve_timeout_s=0.0, solver="sqp")
x0 = np.zeros(N_X)
x0[IX_V] = 12.0
ds, rho, rho_b, vmax = HorizonPlanner(road, cfg).window(0.0, 12.0, cfg)
opt = SpeedOptimizer(horizon_steps=20, solver="sqp", compile=False)
sol = opt.solve(x0=x0, ds_m=ds, curvature_1pm=rho, v_max_mps=vmax, curvature_bound_1pm=rho_b,
                weights=weights_from_config(cfg), limits=limits_from_config(cfg),
                susceptibility=cfg.susceptibility, max_iter=200, timeout_s=None)
print(json.dumps({{"selected": blasfeo.select(), "in_use": blasfeo.in_use(), "used": sol.solver_used,
                   "v": sol.v_mps.tolist()}}))
"""


def _run(choice: str | None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != blasfeo.ENV_VAR}
    if choice is not None:
        env[blasfeo.ENV_VAR] = choice
    route = str(ROOT / "ms_speed_planner" / "data" / "routes" / "alps_furka_pass_west.csv")
    return subprocess.run([sys.executable, "-c", SCRIPT.format(route=route)], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def _result(choice: str | None) -> dict:
    done = _run(choice)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def _avx2_machine() -> bool:
    return blasfeo.INSTALLED_PATH.is_file() and set(blasfeo.REQUIRED_CPU_FLAGS) <= blasfeo._cpu_flags()


def test_casadi_choice_loads_casadis_own_library():
    out = _result("casadi")
    assert out["selected"] == "casadi"
    assert Path(out["in_use"]).parent == CASADI_DIR
    assert out["used"] == "sqp"


@pytest.mark.skipif(not _avx2_machine(), reason="BLASFEO's AVX2 build is not installed, or this CPU lacks AVX2/FMA")
def test_default_loads_the_avx2_build_and_plans_as_casadis_library_does():
    fast, own = _result(None), _result("casadi")
    assert fast["selected"] == str(blasfeo.INSTALLED_PATH)
    # the only BLASFEO mapped, so HPIPM is bound to it
    assert fast["in_use"] == str(blasfeo.INSTALLED_PATH)
    assert fast["used"] == own["used"] == "sqp"
    # the same plan to rounding: the kernels sum in another order
    np.testing.assert_allclose(fast["v"], own["v"], rtol=1e-7)


def test_a_missing_library_is_a_config_error_naming_the_variable(tmp_path):
    done = _run(str(tmp_path / "libblasfeo.so.0"))
    assert done.returncode != 0
    assert "ConfigError" in done.stderr and blasfeo.ENV_VAR in done.stderr and "no such file" in done.stderr


def test_select_is_made_once_per_process(monkeypatch):
    first = blasfeo.select()
    monkeypatch.setenv(blasfeo.ENV_VAR, "/no/such/library")
    assert blasfeo.select() == first
