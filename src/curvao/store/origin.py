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
import hashlib
import platform
import subprocess
from pathlib import Path

__all__ = ["cpu_model", "describe_cpuinfo", "source_identity"]


def cpu_model() -> str:
    """The CPU as a string fine enough to tell two kinds of machine apart.

    ``/proc/cpuinfo``'s model name, then its family, model and stepping and a short hash of
    its feature flags, e.g. ``AMD EPYC (family 25, model 17, stepping 1, flags 3f9c20aa)``:
    a virtual machine may report only a generic name, and two CPUs of one name with other
    vector units (AVX2, AVX-512) make FFTW and OpenBLAS pick other kernels, which round
    differently. Elsewhere, the platform's processor string.
    """
    with contextlib.suppress(OSError):
        described = describe_cpuinfo(Path("/proc/cpuinfo").read_text())
        if described:
            return described
    return platform.processor() or platform.machine() or "unknown"


def describe_cpuinfo(text: str) -> str | None:
    """:func:`cpu_model`'s string from the text of ``/proc/cpuinfo`` (its first processor);
    ``None`` without a model name."""
    fields: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            if fields:
                break  # the first processor's block is enough
            continue
        key, sep, value = line.partition(":")
        if sep:
            fields.setdefault(key.strip(), value.strip())
    name = fields.get("model name")
    if not name:
        return None
    parts = []
    for label, key in (("family", "cpu family"), ("model", "model"), ("stepping", "stepping")):
        if key in fields:
            parts.append(f"{label} {fields[key]}")
    if "flags" in fields:
        flags = " ".join(sorted(fields["flags"].split()))
        parts.append("flags " + hashlib.sha1(flags.encode()).hexdigest()[:8])
    return f"{name} ({', '.join(parts)})" if parts else name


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
