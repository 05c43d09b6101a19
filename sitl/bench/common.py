"""What the benches share: the repository's paths, number formatting, logging, running a
command, the machine description a run records, the SITL Python environment and the fxtrack
executable.

Imported by ``bench_all.py`` and ``bench_robust.py`` (``bench_all`` runs ``bench_robust``'s
matrix in process; neither imports the other at module level, so there is no import circle).
Standard library only.
"""

from __future__ import annotations

import math
import os
import platform
import shlex
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

SITL = Path(__file__).resolve().parents[1]
ROOT = SITL.parent


def loadavg() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


def fmt_num(v: float | None, digits: int = 3) -> str:
    """A number with ``digits`` significant digits (whole numbers from 100 on), thousands
    separated; ``-`` for None."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if v == 0:
        return "0"
    if abs(v) >= 100:
        return f"{v:,.0f}"
    mag = math.floor(math.log10(abs(v)))
    decimals = max(0, digits - 1 - mag)
    return f"{v:,.{decimals}f}"


def ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or b == 0:
        return None
    return a / b


def log(msg: str) -> None:
    print(f"# {time.strftime('%H:%M:%S')} {msg}", file=sys.stderr, flush=True)


def run(cmd: list[str], timeout: float, **kw: Any) -> subprocess.CompletedProcess[str]:
    log("$ " + " ".join(shlex.quote(c) for c in cmd))
    return subprocess.run(cmd, cwd=kw.pop("cwd", ROOT), text=True, capture_output=True,
                          timeout=timeout, **kw)


def machine_info(quick: bool) -> dict[str, Any]:
    info: dict[str, Any] = {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M"),
                            "quick": quick, "load_start": loadavg(),
                            "kernel": f"{platform.system()} {platform.release()}"}
    try:
        info["nproc"] = int(subprocess.run(["nproc"], capture_output=True, text=True,
                                           timeout=10).stdout.strip())
    except (OSError, ValueError, subprocess.SubprocessError):
        info["nproc"] = os.cpu_count()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu_model"] = line.split(":", 1)[1].strip()
                break
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                info["mem_gib"] = round(int(line.split()[1]) / 1024 / 1024, 1)
                break
    except OSError:
        pass
    for key, cmd in (("rustc", ["rustc", "--version"]),
                     ("commit", ["git", "-C", str(ROOT), "describe", "--always", "--dirty"])):
        try:
            info[key] = subprocess.run(cmd, capture_output=True, text=True,
                                       timeout=10).stdout.strip() or "-"
        except (OSError, subprocess.SubprocessError):
            info[key] = "-"
    return info


def requirements_stamp() -> str:
    return "".join((SITL / f).read_text() for f in ("requirements.txt",
                                                     "requirements-bench.txt"))


def ensure_venv() -> Path:
    """``target/sitl-venv`` as ``src/sitl.rs::ensure_python`` builds it (same stamp)."""
    if os.environ.get("FXTRACK_PYTHON"):
        return Path(os.environ["FXTRACK_PYTHON"])
    venv = ROOT / "target" / "sitl-venv"
    python = venv / "bin" / "python"
    stamp = venv / "fxtrack-requirements.txt"
    want = requirements_stamp()

    def ready() -> bool:
        if not python.exists() or not stamp.exists() or stamp.read_text() != want:
            return False
        return subprocess.run([str(python), "-c", "import pymavlink, pytest, numpy"],
                              capture_output=True).returncode == 0

    if ready():
        return python
    log(f"setting up {venv} (once)")
    (ROOT / "target").mkdir(exist_ok=True)
    for cmd in ([os.environ.get("PYTHON3", "python3"), "-m", "venv", "--clear", str(venv)],
                [str(python), "-m", "pip", "install", "--disable-pip-version-check", "-q",
                 "-r", str(SITL / "requirements-bench.txt")]):
        r = run(cmd, timeout=1800)
        if r.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{r.stderr[-3000:]}")
    stamp.write_text(want)
    return python


def fxtrack_exe() -> str:
    return str(ROOT / "target" / "release" / "fxtrack")
