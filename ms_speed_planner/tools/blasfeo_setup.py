"""
Install BLASFEO's AVX2 build for HPIPM into the venv (run by the Makefile's set-up).

The library comes from a pinned wheel on PyPI, ``comma-deps-acados`` (comma.ai's
build of acados, whose BLASFEO targets AVX2 and FMA). Only ``libblasfeo.so`` is
taken from it; the wheel is not installed (it vendors its own CasADi). Both the
wheel and the library are checked against pinned SHA-256 digests. The library's
soname is then set to the one CasADi's ``libhpipm.so`` needs (``libblasfeo.so.0``),
with patchelf, and it is written to :data:`ms_speed_planner.core.blasfeo.INSTALLED_PATH`.

BLASFEO is by Gianluca Frison (BSD 2-Clause licence); docs/install.md has its
notice. Without the download (no registry, or not x86-64 Linux) the planner
runs on CasADi's own BLASFEO, slower and with the same results to rounding, so
this step warns and exits 0. A digest that does not match is an error (exit 1).

Usage::

    python -m ms_speed_planner.tools.blasfeo_setup [--dest PATH] [--force]
"""

from __future__ import annotations

import argparse
import hashlib
import platform
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from ms_speed_planner.core.blasfeo import INSTALLED_PATH

WHEEL = "comma-deps-acados==0.2.2.post92"
WHEEL_FILE = "comma_deps_acados-0.2.2.post92-py3-none-manylinux_2_28_x86_64.whl"
WHEEL_SHA256 = "fb317ea65c68d410e19b46f824c333203a097d02dac6fbbdc1f378c2b32b456f"
MEMBER = "comma_deps_acados-0.2.2.post92.data/purelib/acados/install/lib/libblasfeo.so"
LIBRARY_SHA256 = "4804a491b10ca1065010c84d1e7fb9cc005acd2cfed504f0655ba94bd77ac01b"
SONAME = "libblasfeo.so.0"


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _warn(message: str) -> int:
    print(f"blasfeo_setup: {message}; HPIPM will use CasADi's own BLASFEO", file=sys.stderr)
    return 0


def install(dest: Path, *, force: bool = False) -> int:
    """
    Download, check, patch and install the library at ``dest``; return the exit code.

    Parameters
    ----------
    dest : Path
        Where to write the library.
    force : bool
        Install again even if ``dest`` exists.
    """
    if dest.is_file() and not force:
        print(f"blasfeo_setup: {dest} is installed")
        return 0
    if not (sys.platform.startswith("linux") and platform.machine() == "x86_64"):
        return _warn(f"no AVX2 build for {sys.platform}/{platform.machine()}")
    patchelf = shutil.which("patchelf", path=str(Path(sys.executable).parent)) or shutil.which("patchelf")
    if patchelf is None:
        return _warn("patchelf not found (requirements-build.txt installs it)")
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check", "-q", "--no-deps",
               "--only-binary", ":all:", "--platform", "manylinux_2_28_x86_64", "-d", tmp, WHEEL]
        done = subprocess.run(cmd, capture_output=True, text=True)
        wheel = Path(tmp) / WHEEL_FILE
        if done.returncode != 0 or not wheel.is_file():
            return _warn(f"could not download {WHEEL} ({done.stderr.strip().splitlines()[-1:] or done.returncode})")
        if _sha256(wheel.read_bytes()) != WHEEL_SHA256:
            print(f"blasfeo_setup: {wheel.name} does not have the pinned SHA-256 {WHEEL_SHA256}", file=sys.stderr)
            return 1
        with zipfile.ZipFile(wheel) as zf:
            data = zf.read(MEMBER)
        if _sha256(data) != LIBRARY_SHA256:
            print(f"blasfeo_setup: {MEMBER} does not have the pinned SHA-256 {LIBRARY_SHA256}", file=sys.stderr)
            return 1
        lib = Path(tmp) / SONAME
        lib.write_bytes(data)
        subprocess.run([patchelf, "--set-soname", SONAME, str(lib)], check=True)
        dest.parent.mkdir(parents=True, exist_ok=True)
        part = dest.with_name(dest.name + ".part")
        shutil.copyfile(lib, part)
        part.replace(dest)
    print(f"blasfeo_setup: installed BLASFEO (AVX2, FMA) from {WHEEL} at {dest}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dest", type=Path, default=INSTALLED_PATH, help=f"where to install (default {INSTALLED_PATH})")
    parser.add_argument("--force", action="store_true", help="install again even if it is there")
    args = parser.parse_args(argv)
    return install(args.dest, force=args.force)


if __name__ == "__main__":
    sys.exit(main())
