"""qlog's numba kernels import and run from an install the user cannot write to.

Each test copies the ``qlog`` package to a folder of read-only modes and runs a subprocess that
imports modules with cached kernels, compiles one kernel and raises numba warnings; a static test
checks that every kernel module takes ``njit`` from :mod:`qlog._numba_cache`.

The test suite runs as root, and root writes through read-only modes (``CAP_DAC_OVERRIDE``). So when
root, the subprocess is started through ``setpriv --bounding-set=-dac_override,...``: it stays uid 0
(it can still run the interpreter, which may live in root's 0700 home, and read the root-owned test
folders) but loses the capabilities that bypass file modes, so the read-only copy is as unwritable to
it as a system install is to an ordinary user; the subprocess checks this itself before importing. A
read-only bind mount would need mount privileges, and faking numba's writability probe would test
the fake. Under an ordinary user the modes alone suffice.
"""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DROP_DAC = ["setpriv", "--bounding-set=-dac_override,-dac_read_search,-fowner"]

CHILD = r"""
import os, sys, warnings
site = sys.argv[1]
try:
    open(os.path.join(site, "qlog", "signal", "probe"), "w")
    print("package writable")
except OSError:
    pass
import qlog
assert qlog.__file__.startswith(site), qlog.__file__
from qlog.signal import fasttrig, notch_firmware  # notch_kernel, bf_replay: the same, plus 3 s of scipy
from qlog.io.blackbox import decode as blackbox_decode
assert blackbox_decode._jit() is not None
print("sin", fasttrig.sin_approx_f64(0.5))
from numba.core.errors import NumbaDeprecationWarning, NumbaPerformanceWarning
warnings.warn("numba chatter", NumbaPerformanceWarning)
warnings.warn("numba chatter", NumbaDeprecationWarning)
print("cache dir", os.environ.get("NUMBA_CACHE_DIR"))
"""


def _freeze(folder: Path) -> None:
    for p in [folder, *folder.rglob("*")]:
        p.chmod(stat.S_IMODE(p.stat().st_mode) & ~0o222)


def _thaw(folder: Path) -> None:
    for p in [folder, *folder.rglob("*")]:
        p.chmod(stat.S_IMODE(p.stat().st_mode) | 0o200)


@pytest.fixture
def readonly(tmp_path):
    """A read-only copy of the package, a read-only home, and a runner for unprivileged subprocesses."""
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("running as root without setpriv: cannot make a folder unwritable to a child")
        probe = subprocess.run([*DROP_DAC, "true"], capture_output=True, check=False)
        if probe.returncode != 0:
            pytest.skip(f"setpriv cannot drop capabilities here: {probe.stderr.decode().strip()}")
    site, home = tmp_path / "site", tmp_path / "home"
    # copytree follows symlinks, so qlog/schemas (a link to ../schemas in the repository) is copied
    shutil.copytree(ROOT / "qlog", site / "qlog", ignore=shutil.ignore_patterns("__pycache__"))
    home.mkdir()
    _freeze(site)
    _freeze(home)

    def run(**env_extra: str) -> subprocess.CompletedProcess:
        env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "XDG_"))}
        env.update(PYTHONPATH=str(site), HOME=str(home), **env_extra)
        prefix = DROP_DAC if os.geteuid() == 0 else []
        return subprocess.run([*prefix, sys.executable, "-c", CHILD, str(site)], capture_output=True,
                              text=True, env=env, cwd=tmp_path, timeout=300, check=False)

    yield run
    _thaw(site)
    _thaw(home)


def test_unwritable_package_caches_in_the_user_cache_folder(readonly, tmp_path):
    cache = tmp_path / "cache"
    r = readonly(XDG_CACHE_HOME=str(cache))
    assert r.returncode == 0, r.stderr
    assert "package writable" not in r.stdout
    assert "sin 0.47942" in r.stdout
    assert f"cache dir {cache / 'qlog' / 'numba'}" in r.stdout
    assert list((cache / "qlog" / "numba").rglob("fasttrig.sin_approx_f64-*.nbi"))
    assert "chatter" not in r.stderr and "Numba" not in r.stderr, r.stderr


def test_nothing_writable_runs_without_caching(readonly, tmp_path):
    """Read-only package and read-only home (numba's own fallback folder is there too): numba would
    raise "cannot cache function ...: no locator available" on import; qlog compiles uncached."""
    r = readonly(XDG_CACHE_HOME=str(tmp_path / "home" / ".cache"))
    assert r.returncode == 0, r.stderr
    assert "package writable" not in r.stdout
    assert "sin 0.47942" in r.stdout
    assert "cache dir None" in r.stdout
    assert "chatter" not in r.stderr and "Numba" not in r.stderr, r.stderr


def test_every_kernel_module_uses_qlogs_njit():
    """numba's own njit would bypass the no-cache fallback and the warning filter."""
    offenders = []
    for f in sorted((ROOT / "qlog").rglob("*.py")):
        text = f.read_text(encoding="utf-8")
        if "from numba import" in text and "njit" in text.split("from numba import", 1)[1].split("\n", 1)[0]:
            offenders.append(f.name)
        if "numba.njit(" in text and f.name != "_numba_cache.py":
            offenders.append(f.name)
    assert offenders == []
    assert "from qlog._numba_cache import njit" in (ROOT / "qlog" / "vibration" / "bf_replay.py").read_text()
