"""A long reproduction run kept in the repository as it goes, and its published stores.

A paper-scale run takes longer than a working sitting and may be continued on another
machine. :func:`run` drives it in steps that each end with something kept: the sweep is
run split by (realisation, seeing) (``sweep.split: seeing``); every finished part store is
copied into the run directory (:func:`archive`) with a ledger entry (which commit and
package tree made it, on which CPU, in how many seconds), and can be committed at once. A
later invocation, on a fresh clone, first rebuilds the cheap inputs (system, FFT plans,
bank), restores the archived stores into ``results/`` (:func:`restore`) and goes on with
the others. When every part is there, the remaining stages run one at a time, each store
copied into the run directory, its bulky arrays rounded for publication
(:mod:`curvao.release.compact`) and committed as soon as it is made; last come the
figures and a manifest (:func:`write_manifest`).

One physics: every archived part must come from one ``package_tree`` (the git tree hash
of ``src/curvao``, :mod:`curvao.store.origin`), and that of the code running now;
:func:`check_one_physics` refuses anything else, naming the parts, so a part made by
other code is remade, never merged. FFTW plans are kept in the run directory
(``fftw-wisdom.json``, through ``CURVAO_FFTW_WISDOM``), so that every sitting on the same
kind of CPU transforms with the same plans.

Layout of a run directory (e.g. ``published/paper``)::

    config.yaml          the run's configuration, merged onto config/config.yaml
    ledger.json          one entry per archived store
    parts/sweep/realization_<r>/seeing_<i>.zarr
    <stage>.zarr         final stores (sweep, longexposure, fits, k3, adaptive, ...)
    figures/*.png
    manifest.json        commit, package tree, configuration hash, CPUs, wall times
    fftw-wisdom.json
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from curvao.config.loading import load_settings
from curvao.config.settings import Settings
from curvao.pipeline.sweep.store import part_labels
from curvao.release.compact import compact_run
from curvao.release.ledger import (
    LEDGER,
    check_one_physics,
    check_run,
    read_ledger,
    store_damage,
    write_ledger,
)
from curvao.store.origin import source_identity
from curvao.store.zarr_io import open_store

__all__ = [
    "FINAL_STORES",
    "archive",
    "check_one_physics",
    "check_run",
    "final_targets",
    "part_targets",
    "restore",
    "run",
    "write_manifest",
]

#: Stores of a finished run that are published (system and bank rebuild in minutes).
FINAL_STORES = ("sweep", "longexposure", "fits", "k3", "adaptive", "magnitude_scan")


def part_targets(settings: Settings) -> list[str]:
    """The sweep's part stores (relative to the working directory), in the order they run:
    realisation 0 first (the others plan their windows on it), each by seeing."""

    return [
        f"results/sweep/realization_{r}/seeing_{label}.zarr"
        for r in range(settings.realizations.count)
        for label in part_labels(settings)
    ]


def _benchmark_seconds(path: Path) -> float | None:
    """Wall seconds of a job from its Snakemake ``benchmark:`` file (column ``s``)."""
    try:
        header, row = path.read_text().splitlines()[:2]
        return float(row.split("\t")[header.split("\t").index("s")])
    except (OSError, ValueError, IndexError):
        return None


def _copy_store(src: Path, dst: Path) -> None:
    tmp = dst.with_name(f".{dst.name}.copy")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(src, tmp)
    shutil.rmtree(dst, ignore_errors=True)
    tmp.replace(dst)


def archive(workdir: Path, dest: Path, targets: Sequence[str], kind: str = "part") -> list[str]:
    """Copy finished stores of ``targets`` not archived yet from ``workdir`` into ``dest``.

    A part ``results/sweep/...`` goes to ``dest/parts/sweep/...``, a final store
    ``results/<name>`` to ``dest/<name>``. Each gets a ledger entry: the store's
    provenance (commit, package tree, CPU, creation time) and the wall seconds of the job
    that made it (``logs/benchmarks/``, where the rule has a ``benchmark:``).

    Returns
    -------
    list of str
        The targets archived now.
    """

    ledger = read_ledger(dest)
    done = []
    for target in targets:
        src = workdir / target
        if not src.exists():
            continue
        rel = Path(target).relative_to("results")
        dst = dest / ("parts" if kind == "part" else "") / rel
        attrs = open_store(src).attrs
        entry = {
            k: attrs.get(k)
            for k in ("git_commit", "package_tree", "cpu_model", "created_utc", "stage_hash")
        }
        bench = workdir / "logs" / "benchmarks" / rel.with_suffix(".tsv")
        entry["wall_s"] = _benchmark_seconds(bench)
        key = str(dst.relative_to(dest))
        if ledger.get(key, {}).get("created_utc") == entry["created_utc"] and dst.exists():
            continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        _copy_store(src, dst)
        ledger[key] = entry
        done.append(target)
    write_ledger(dest, ledger)
    return done


def restore(dest: Path, workdir: Path) -> list[str]:
    """Copy the archived stores of ``dest`` into ``workdir/results`` (where missing): the
    parts first, then the final stores in the order of :data:`FINAL_STORES`, each newer
    than the rebuilt inputs and than the stores restored before it, so that Snakemake
    keeps them. Each is verified against its checksums first.

    Raises
    ------
    ValueError
        For a kept store that does not verify (nothing is restored over it), naming it.
    """
    ledger = read_ledger(dest)
    parts = sorted(k for k in ledger if k.startswith("parts/"))
    finals = [f"{name}.zarr" for name in FINAL_STORES if f"{name}.zarr" in ledger]
    restored = []
    stamp = time.time()
    for key in [*parts, *finals]:
        rel = Path(key).relative_to("parts") if key.startswith("parts/") else Path(key)
        target = workdir / "results" / rel
        if target.exists() or not (dest / key).exists():
            continue
        found = store_damage(dest / key)
        if found:
            raise ValueError(
                f"{found}; restore it from git (git checkout -- {dest / key}), or delete it "
                f"and its entry in {dest / LEDGER} to remake it"
            )
        target.parent.mkdir(parents=True, exist_ok=True)
        _copy_store(dest / key, target)
        stamp = max(stamp + 1e-3, time.time())
        for path in [target, *target.rglob("*")]:
            os.utime(path, (stamp, stamp))
        restored.append(str(target.relative_to(workdir)))
    return restored


def write_manifest(
    dest: Path, settings: Settings, workdir: Path, allow_modified: bool = False
) -> dict:
    """``dest/manifest.json``: what was run, by which code, on which machines, how long.

    Keys: ``git_commits`` and ``package_tree`` (one, :func:`check_one_physics`),
    ``config_hash``, ``cpu_models``, ``stores`` (final stores present), ``rule_wall_s``
    (wall seconds of every job from its Snakemake benchmark file, by rule and wildcards;
    archived parts from the ledger), ``total_wall_s``, ``written_utc`` and ``open_with``.
    """
    ledger = read_ledger(dest)
    tree = check_one_physics(dest, allow_modified=allow_modified)
    walls: dict[str, float | None] = {}
    bench_dir = workdir / "logs" / "benchmarks"
    if bench_dir.exists():
        for path in sorted(bench_dir.rglob("*.tsv")):
            walls[str(path.relative_to(bench_dir).with_suffix(""))] = _benchmark_seconds(path)
    for key, entry in ledger.items():
        name = (
            str(Path(key).relative_to("parts").with_suffix(""))
            if key.startswith("parts/")
            else None
        )
        if name and walls.get(name) is None:
            walls[name] = entry.get("wall_s")
    manifest = {
        "package_tree": tree,
        "git_commits": sorted({str(e.get("git_commit")) for e in ledger.values()}),
        "config_hash": settings.config_hash,
        "cpu_models": sorted({str(e.get("cpu_model")) for e in ledger.values()}),
        "stores": sorted(p.name for p in dest.glob("*.zarr")),
        "rule_wall_s": walls,
        "total_wall_s": sum(v for v in walls.values() if v is not None),
        "written_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "open_with": "xarray.open_zarr('<store>.zarr'); curvao show <store>.zarr",
    }
    (dest / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def _snakemake(workdir: Path, configfile: Path, targets: Sequence[str], cores: int) -> None:
    snakefile = Path(__file__).resolve().parents[3] / "Snakefile"
    cmd = [
        sys.executable, "-m", "snakemake", f"-j{cores}", "--snakefile", str(snakefile),
        "--directory", str(workdir), "--rerun-incomplete", *targets,
        "--configfile", str(configfile),
    ]  # fmt: skip
    print("curvao publish:", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def _git_commit(dest: Path, message: str, tries: int = 5, wait_s: float = 10.0) -> bool:
    """Commit everything under ``dest`` (and nothing else). A busy index (another git
    command running in the same checkout) is retried; if every try fails the run goes on
    (the stores stay in ``dest`` and the next commit takes them). Returns whether ``dest``
    is committed."""
    for attempt in range(tries):
        try:
            subprocess.run(["git", "-C", str(dest), "add", "--", "."], check=True)
            staged = subprocess.run(
                ["git", "-C", str(dest), "diff", "--cached", "--quiet", "--", "."], check=False
            )
            if staged.returncode:
                subprocess.run(
                    ["git", "-C", str(dest), "commit", "-q", "-m", message, "--", "."],
                    check=True,
                )
            return True
        except subprocess.CalledProcessError as err:
            print(f"curvao publish: git failed ({err}); try {attempt + 1} of {tries}", flush=True)
            time.sleep(wait_s)
    print(f"curvao publish: warning: {dest} not committed: {message}", flush=True)
    return False


def final_targets(settings: Settings) -> list[str]:
    """The final stores (relative to the working directory), in the order they are made."""
    return [
        f"results/{name}.zarr"
        for name in FINAL_STORES
        if name != "magnitude_scan" or settings.magnitude_scan is not None
    ]


def run(
    dest: Path,
    workdir: Path,
    cores: int = 2,
    commit: bool = False,
    until: str = "all",
    allow_modified: bool = False,
) -> None:
    """Run (or resume) the reproduction of ``dest/config.yaml`` in ``workdir``.

    Parameters
    ----------
    dest : Path
        The run directory (kept in the repository).
    workdir : Path
        Where Snakemake runs (``results/``, ``logs/``); scratch.
    cores : int
        Snakemake's ``-j``.
    commit : bool
        Commit ``dest`` (``git commit -- dest``) after every archived part and store.
    until : {"all", "sweep"}
        Stop after the sweep's parts, or run every stage and publish.
    allow_modified : bool
        Run uncommitted code (to try the tool out; such a run cannot be published).
    """
    dest, workdir = Path(dest).absolute(), Path(workdir).absolute()
    configfile = dest / "config.yaml"
    settings = load_settings(configfile)
    if settings.sweep.split != "seeing":
        raise ValueError(f"{configfile}: a kept run needs sweep.split: seeing")
    identity = source_identity()
    check_one_physics(dest, identity["package_tree"], allow_modified)
    os.environ["CURVAO_FFTW_WISDOM"] = str(dest / "fftw-wisdom.json")
    workdir.mkdir(parents=True, exist_ok=True)
    _snakemake(workdir, configfile, ["results/bank.zarr"], cores)
    restored = restore(dest, workdir)
    print(f"curvao publish: restored {len(restored)} archived stores", flush=True)
    for target in part_targets(settings):
        if (workdir / target).exists():
            continue
        _snakemake(workdir, configfile, [target], cores)
        if archive(workdir, dest, [target]) and commit:
            _git_commit(dest, f"published run: {Path(target).relative_to('results')}")
    if until == "sweep":
        return
    for target in final_targets(settings):
        # one stage at a time, each kept (and committed) as soon as it is made; a store
        # restored from the archive is left to the final "all" (which remakes it if stale)
        if (workdir / target).exists():
            continue
        _snakemake(workdir, configfile, [target], cores)
        if archive(workdir, dest, [target], kind="final"):
            compact_run(dest)
            if commit:
                _git_commit(dest, f"published run: {Path(target).relative_to('results')}")
    _snakemake(workdir, configfile, ["all"], cores)
    archive(workdir, dest, final_targets(settings), kind="final")
    figures = workdir / "results" / "figures"
    if figures.exists():
        (dest / "figures").mkdir(exist_ok=True)
        for png in figures.glob("*.png"):
            shutil.copy2(png, dest / "figures" / png.name)
    write_manifest(dest, settings, workdir, allow_modified)
    compact_run(dest)  # rounds what "all" remade; records the rounding and bytes in the manifest
    if commit:
        _git_commit(dest, "published run: final stores, figures and manifest")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m curvao.release.publish",
        description="Run or resume a reproduction kept in the repository part by part.",
    )
    parser.add_argument("dest", type=Path, help="run directory holding config.yaml")
    parser.add_argument("--workdir", type=Path, default=Path("run"), help="scratch (default run/)")
    parser.add_argument("--cores", type=int, default=2)
    parser.add_argument("--commit", action="store_true", help="git commit dest after each part")
    parser.add_argument("--until", choices=("all", "sweep"), default="all")
    parser.add_argument(
        "--allow-modified", action="store_true", help="run uncommitted code (not publishable)"
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="only check the run directory as a whole (stores, ledger, manifest); exit 1 if "
        "anything is wrong",
    )
    args = parser.parse_args(argv)
    if args.check:
        problems = check_run(args.dest)
        for line in problems:
            print(f"curvao publish: {line}", file=sys.stderr)
        print(f"{args.dest}: {'whole' if not problems else f'{len(problems)} problem(s)'}")
        return 1 if problems else 0
    try:
        run(args.dest, args.workdir, args.cores, args.commit, args.until, args.allow_modified)
    except ValueError as err:  # a run directory, ledger or configuration it cannot use
        print(f"curvao publish: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
