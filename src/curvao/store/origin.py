"""Where a result was computed: the source revision and the machine.

Every store records :func:`source_identity` in its provenance. ``package_tree`` is the
git tree hash of ``src/curvao``: two checkouts with the same hash run the same package
code, whatever else (tests, docs, workflow) differs, so results made at two commits with
one ``package_tree`` are made by one physics. A checkout with uncommitted changes to the
package gets ``+modified`` appended; outside a git checkout (an installed wheel) the
revision fields are ``unknown``.
"""

from __future__ import annotations

import contextlib
import functools
import platform
import subprocess
from pathlib import Path

__all__ = ["cpu_model", "source_identity"]


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), or the platform's processor string."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine() or "unknown"


def _git(repo: Path, *args: str) -> str | None:
    try:
        proc = subprocess.run(
            ["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=20
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return proc.stdout.strip() if proc.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def source_identity() -> dict[str, str]:
    """``git_commit``, ``package_tree`` and ``cpu_model`` of this process.

    Returns
    -------
    dict of str to str
        ``git_commit``: the checked-out commit of the repository curvao is imported from;
        ``package_tree``: git tree hash of its ``src/curvao`` at that commit, with
        ``+modified`` if the working tree differs from it there; ``cpu_model``. The
        revision fields are ``unknown`` outside a git checkout.
    """
    package = Path(__file__).resolve().parents[1]
    repo = package.parents[1]
    commit = _git(repo, "rev-parse", "HEAD") if (repo / "src" / "curvao") == package else None
    tree = None
    if commit:
        tree = _git(repo, "rev-parse", "HEAD:src/curvao")
        status = _git(repo, "status", "--porcelain", "--untracked-files=normal", "--", "src/curvao")
        if tree and status:
            tree += "+modified"
    return {
        "git_commit": commit or "unknown",
        "package_tree": tree or "unknown",
        "cpu_model": cpu_model(),
    }
